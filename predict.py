"""Predict and draw frames: ``python predict.py ckpt=<.ckpt | .pt> [frames=0,3|all] [out=DIR] [score=0.3]
[world=true] [overrides]``.

Writes per-frame predictions (boxes JSON, per-point labels, rendered depth/RGB) and pictures; see
:mod:`unipad.app.predict`. For the synthetic world alone: ``python -m unipad.data.synthetic.world_export --out DIR``.
"""
import sys
from pathlib import Path

from unipad.app.cli import compose_train, parse_bool, parse_float, run_tool


def main(argv: list[str]) -> int:
    def job(args: dict, overrides: list[str]) -> None:
        from unipad.app.predict import predict  # heavy (torch, Lightning): after --help and arguments

        predict(args["ckpt"], overrides, args.get("out"), args.get("frames"), parse_float("score", args.get("score")),
                parse_bool("world", args.get("world", "false")), compose_train(Path(__file__).resolve().parent / "conf"))

    return run_tool("predict", argv, job, required=("ckpt",), optional=("out", "frames", "score", "world"))


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
