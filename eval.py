"""Evaluate a saved model: ``python eval.py ckpt=<.ckpt | finetuned.pt | pretrained.pt> [out=DIR] [overrides]``.

The model is rebuilt from the run config stored in the file and validated; see :mod:`unipad.evaluate`.
"""
import sys
from pathlib import Path

from unipad.cli import compose_train, run_tool


def main(argv: list[str]) -> int:
    from unipad.evaluate import evaluate

    def job(args: dict, overrides: list[str]) -> None:
        evaluate(args["ckpt"], overrides, args.get("out"), compose_train(Path(__file__).resolve().parent / "conf"))

    return run_tool("eval", argv, job, required=("ckpt",), optional=("out",))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
