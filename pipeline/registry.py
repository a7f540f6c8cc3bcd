"""Finds the stages: every package under `stages/` that declares `STAGE`, or a module named by
`GRASPLINE_STAGES` that lists `STAGES` (the tests' small DAGs)."""
from __future__ import annotations

import importlib
import os
import sys
from dataclasses import dataclass
from pathlib import Path

from pipeline.stage import Stage
from schemas.errors import GrasplineError

REPO_ROOT = Path(__file__).resolve().parent.parent


def resolve_input(path: str) -> Path:
    """Where an external input named in params lives: `~` expanded, a relative path taken from the
    repository root. The one place such paths are resolved; stages read them from `ctx.inputs`."""
    p = Path(path).expanduser()
    return p if p.is_absolute() else REPO_ROOT / p


@dataclass(frozen=True)
class Dag:
    stages: dict[str, Stage]   # in topological order
    profiles_file: Path
    source_root: Path

    def upstream_closure(self, names) -> list[str]:
        """`names` and everything upstream of them, in topological order."""
        needed: set[str] = set()
        todo = list(names)
        while todo:
            name = todo.pop()
            if name in needed:
                continue
            if name not in self.stages:
                raise GrasplineError(f"unknown stage {name!r}; known: {', '.join(self.stages)}")
            needed.add(name)
            todo.extend(self.stages[name].upstream)
        return [n for n in self.stages if n in needed]

    def downstream(self, name: str) -> list[str]:
        out = [name]
        for other, stage in self.stages.items():
            if any(u in out for u in stage.upstream) and other not in out:
                out.append(other)
        return out


def load_dag() -> Dag:
    module_name = os.environ.get("GRASPLINE_STAGES")
    if module_name:
        if str(REPO_ROOT) not in sys.path:  # test DAGs live in tests/, which is not installed
            sys.path.insert(0, str(REPO_ROOT))
        module = importlib.import_module(module_name)
        stages = list(module.STAGES)
        profiles = Path(getattr(module, "PROFILES_FILE", REPO_ROOT / "stages" / "profiles.toml"))
    else:
        stages = []
        for init in sorted((REPO_ROOT / "stages").glob("*/__init__.py")):
            module = importlib.import_module(f"stages.{init.parent.name}")
            if hasattr(module, "STAGE"):
                stages.append(module.STAGE)
        profiles = REPO_ROOT / "stages" / "profiles.toml"
    return Dag(stages=_toposort(stages), profiles_file=profiles, source_root=REPO_ROOT)


def _toposort(stages: list[Stage]) -> dict[str, Stage]:
    by_name = {s.name: s for s in stages}
    for s in stages:
        for u in s.upstream:
            if u not in by_name:
                raise ValueError(f"stage {s.name!r} reads unknown stage {u!r}")
    ordered: dict[str, Stage] = {}
    visiting: set[str] = set()

    def visit(name):
        if name in ordered:
            return
        if name in visiting:
            raise ValueError(f"the DAG has a cycle through stage {name!r}")
        visiting.add(name)
        for u in by_name[name].upstream:
            visit(u)
        ordered[name] = by_name[name]

    for s in stages:
        visit(s.name)
    return ordered
