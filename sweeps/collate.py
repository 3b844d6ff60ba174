"""Collate a Hydra multirun folder into a markdown table (and optionally a plot): the CLI of :mod:`unipad.sweeps.collate`.

    python sweeps/collate.py outputs/multirun/mask_ratio_<time> --metric val/depth_l1 [--out table.md] [--plot plot.png]
    python sweeps/collate.py outputs/multirun/renderer_<time> --stage finetune --metric val/NDS
"""
from unipad.sweeps.collate import main

if __name__ == "__main__":
    raise SystemExit(main())
