"""Every ``python train.py ...`` line of the README and docs/*.md composes and passes the recipe checks as written.

The lines are read from the fenced ``bash`` blocks (continuations joined, comments dropped). Placeholders of
paths (RUN, PATH, <time>, /data/nuscenes) are plain strings to Hydra, so the line composes as a user would type it;
a multirun (``-m``) line composes with the first value of each swept key. What this does not catch (a command that
composes but fails when it runs) the integration tests run at ``preset=test``: tests/integration/.
"""
from __future__ import annotations

import re
import shlex
from pathlib import Path

from hydra import compose, initialize_config_dir

import unipad  # noqa: F401  (config resolvers)
from unipad.app.config_checks import check_recipe, check_recipe_overrides

ROOT = Path(__file__).resolve().parents[2]
DOCS = [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def bash_lines(path: Path) -> list[tuple[int, str]]:
    """(line number, command) of every command in the ``bash`` fences of ``path`` (benchmarks/doc_commands.py's
    extraction, which runs them)."""
    import sys

    sys.path.insert(0, str(ROOT / "benchmarks"))
    import doc_commands

    return doc_commands.bash_lines(path.read_text())


def train_commands() -> list[tuple[str, list[str]]]:
    cmds = []
    for path in DOCS:
        for n, line in bash_lines(path):
            words = shlex.split(re.sub(r"\$\{?[A-Z_][A-Z0-9_]*\}?", "/tmp/RUN/", line), comments=True)  # the shell expands $RUN
            if words[:2] == ["python", "train.py"]:
                cmds.append((f"{path.relative_to(ROOT)}:{n}", words[2:]))
    return cmds


def first_values(args: list[str]) -> list[str] | None:
    """A multirun's overrides with the first value of each sweep; None for a line this test cannot compose
    (``--config-dir``: the sweep files, composed by tests/unit/conf)."""
    if "--config-dir" in args or "--config-name" in args:
        return None
    out = []
    for a in args:
        if a == "-m":
            continue
        key, eq, value = a.partition("=")
        if eq and "," in value and not value.startswith("["):
            value = value.split(",")[0]
        out.append(f"{key}{eq}{value}")
    return out


COMMANDS = train_commands()


def test_the_docs_have_train_commands():
    assert len(COMMANDS) >= 20 and any(w.startswith("experiment=paper_") for _, a in COMMANDS for w in a)


def test_every_doc_train_command_composes():
    failures = []
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        for where, args in COMMANDS:
            overrides = first_values(args)
            if overrides is None:
                continue
            try:
                check_recipe_overrides(overrides, ROOT / "conf")
                cfg = compose(config_name="train", overrides=overrides, return_hydra_config=True)
                check_recipe(cfg, cfg.hydra.runtime.choices)
            except Exception as e:  # noqa: BLE001  (every failure is listed with its line)
                failures.append(f"{where}: python train.py {' '.join(args)}\n    {type(e).__name__}: "
                                f"{str(e).splitlines()[0]}")
    assert not failures, "\n".join(failures)
