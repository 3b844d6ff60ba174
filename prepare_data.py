"""Render a run's synthetic data first: ``python prepare_data.py [workers=N] [splits=train,val] [overrides]``.

The overrides are train.py's (``preset=paper data=synthetic``); see :mod:`unipad.app.prepare_data`.
"""
import sys
from pathlib import Path

from unipad.app.cli import compose_train, run_tool


def main(argv: list[str]) -> int:
    def job(args: dict, overrides: list[str]) -> None:
        from unipad.app.prepare_data import prepare  # heavy (torch, Lightning): after --help and arguments

        workers = args.get("workers")
        if workers is not None:
            try:
                workers = int(workers)
            except ValueError:
                raise ValueError(f"prepare_data: workers={workers}: expected a positive number of processes") from None
        splits = [s for s in args.get("splits", "train,val").split(",") if s]
        prepare(overrides, compose_train(Path(__file__).resolve().parent / "conf"), workers, splits)

    return run_tool("prepare_data", argv, job, optional=("workers", "splits"))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
