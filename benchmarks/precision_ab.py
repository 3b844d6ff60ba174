"""Interleaved A/B of float32 against bf16 mixed precision (``trainer.precision=bf16-mixed``) per job kind, on CPU.

    python benchmarks/precision_ab.py [--preset cpu] [--rounds 4] [--only NAME ...] [--out benchmarks/results/precision_ab.json]

Per case (``step_ab.CASES``: the fine-tunes without augmentation): one process builds the task from the composed config at ``--preset``, takes one real batch
of the synthetic world and alternates training steps without and with ``torch.autocast("cpu", torch.bfloat16)``
around the forward, as Lightning's ``bf16-mixed`` does (loss as each task's ``training_step`` computes it,
backward, the recipe's optimizer step), ``--rounds`` of each after one warm-up step of each; best per precision
and their ratio. The render head, the geometry and the lift's projection stay float32 under autocast by design
(``tests/unit/test_amp.py``). Speed only: whether bf16 trains as well is a separate measurement (docs/benchmarks.md,
"bf16 mixed precision on CPU").
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import torch

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "benchmarks"))

from step_ab import CASES  # the same job kinds as the A/B against an older tree


def measure(overrides: list[str], preset: str, rounds: int) -> dict:
    import step
    from hydra.utils import instantiate

    cfg = step._compose([f"preset={preset}", *overrides])
    dm = instantiate(cfg.data)
    dm.setup("fit")
    batch = next(iter(dm.train_dataloader()))
    task = instantiate(cfg.task).train()
    optimizer = task.optimizer_factory(params=task.param_groups())

    def one(i: int, bf16: bool) -> float:
        t0 = time.perf_counter()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            loss = step.step_loss(task, batch, i)
        loss.backward()
        optimizer.step()
        optimizer.zero_grad(set_to_none=True)
        return time.perf_counter() - t0

    one(0, False)
    one(0, True)
    times: dict[str, list[float]] = {"fp32": [], "bf16": []}
    for r in range(rounds):
        for name, bf16 in (("fp32", False), ("bf16", True)):
            times[name].append(one(r + 1, bf16))
    best = {k: min(v) for k, v in times.items()}
    return {"times": times, "fp32_best_s": best["fp32"], "bf16_best_s": best["bf16"],
            "fp32_over_bf16": best["fp32"] / best["bf16"]}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--preset", default="cpu")
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--only", nargs="*", help=f"case names (default: all): {', '.join(CASES)}")
    ap.add_argument("--out", type=Path, default=ROOT / "benchmarks" / "results" / "precision_ab.json")
    args = ap.parse_args(argv)
    unknown = sorted(set(args.only or []) - set(CASES))
    if unknown:
        ap.error(f"--only {unknown}: unknown case(s); expected names of CASES")
    rows = {}
    for name, overrides in CASES.items():
        if args.only and name not in args.only:
            continue
        rows[name] = measure(overrides, args.preset, args.rounds)
        print(f"{name}: fp32 {rows[name]['fp32_best_s']:.3f} s, bf16-mixed {rows[name]['bf16_best_s']:.3f} s",
              flush=True)
    print(f"\nprecision A/B, preset={args.preset}, {torch.get_num_threads()} thread(s), best of {args.rounds} "
          "interleaved steps")
    print("| case | fp32 best s | bf16-mixed best s | fp32 / bf16 |")
    print("|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['fp32_best_s']:.3f} | {r['bf16_best_s']:.3f} | {r['fp32_over_bf16']:.2f} |")
    from unipad.artifacts.checkpoint import write_json

    write_json(args.out, {"preset": args.preset, "threads": torch.get_num_threads(), "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
