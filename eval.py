"""Evaluate a saved model: ``python eval.py ckpt=<.ckpt | finetuned.pt | pretrained.pt | folder/> [out=DIR] [overrides]``.

The model is rebuilt from the run config stored in the file and validated; a folder (``RUN/checkpoints/``) scores
every checkpoint in it, in step order, and collates them; see :mod:`unipad.app.evaluate`.
"""
import sys
from pathlib import Path

from unipad.app.cli import compose_train, run_tool


def main(argv: list[str]) -> int:
    def job(args: dict, overrides: list[str]) -> None:
        from unipad.app.evaluate import evaluate, evaluate_all  # heavy (torch, Lightning): after --help and arguments

        score = evaluate_all if Path(args["ckpt"]).is_dir() else evaluate
        score(args["ckpt"], overrides, args.get("out"), compose_train(Path(__file__).resolve().parent / "conf"))

    return run_tool("eval", argv, job, required=("ckpt",), optional=("out",))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
