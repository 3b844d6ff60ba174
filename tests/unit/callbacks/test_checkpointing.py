"""The run's signal handling around checkpoints: a first signal is recorded, a second stops at once."""
import os

import pytest


def test_graceful_stop_records_the_first_signal_and_a_second_stops_at_once():
    import signal

    from unipad.callbacks.checkpointing import GracefulStop, TrainingInterrupted

    before = signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)
    stop = GracefulStop()
    stop.install()
    try:
        assert signal.getsignal(signal.SIGTERM) == stop._handle
        os.kill(os.getpid(), signal.SIGINT)  # handled in the main thread before the next bytecode
        assert stop.signum == signal.SIGINT
        with pytest.raises(KeyboardInterrupt):
            os.kill(os.getpid(), signal.SIGINT)
        assert (signal.getsignal(signal.SIGINT), signal.getsignal(signal.SIGTERM)) == before  # given back
    finally:
        stop.restore()
    e = TrainingInterrupted(signal.SIGTERM, 7)
    assert (str(e), e.exit_code) == ("interrupted by SIGTERM at step 7; resume with resume=auto", 143)
    assert TrainingInterrupted(signal.SIGINT, 0).exit_code == 130
