"""How a stage declares itself."""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Callable


@dataclass(frozen=True)
class Stage:
    """One node of the DAG. Declared in `stages/<name>/__init__.py`; `run` is imported only to build.

    name: the stage's name (also its folder under the store).
    params: a frozen dataclass type; its defaults are overridden by the profile, then by `--param`.
    run: "module:function" that takes a `pipeline.context.Context`.
    upstream: names of the stages whose artifacts it reads.
    inputs: external inputs derived from the params: {name: path}. Their content hash is in the key.
    key_params: the params as they enter the key (default: every field). A stage whose params name
      where an external input lives returns them without the location, so the key follows the
      input's content (hashed through `inputs`), not where it is on disk.
    outputs: what the artifact must hold (`schemas.outputs` Table / Array / File entries, declared in
      the stage's `schemas/` module); the engine checks them before the commit.
    threads: the math threads the stage's process uses, from its params (default 1); the scheduler
      keeps the running stages' threads within `--jobs`.
    sharded: the stage maps shards over worker processes (`ctx.map`); the scheduler grants it between 1
      and `--workers` workers, as many as are free when it starts (results do not depend on how many).
    schema_version: bump when the artifact's layout changes without a code change that shows it.
    run_facts: files of the artifact whose bytes hold facts of the run (times, the git commit) beside
      its results; the lock's digest leaves them out, as it does every stage's log.
    """

    name: str
    params: type
    run: str
    upstream: tuple[str, ...] = ()
    inputs: Callable[[object], dict[str, str]] = field(default=lambda params: {})
    key_params: Callable[[object], dict] | None = None
    outputs: tuple = ()
    threads: Callable[[object], int] = field(default=lambda params: 1)
    sharded: bool = False
    schema_version: int = 1
    run_facts: tuple[str, ...] = ()
    doc: str = ""

    def __post_init__(self):
        if not dataclasses.is_dataclass(self.params) or not self.params.__dataclass_params__.frozen:
            raise TypeError(f"stage {self.name!r}: params must be a frozen dataclass, got {self.params!r}")
        if ":" not in self.run:
            raise ValueError(f"stage {self.name!r}: run must be 'module:function', got {self.run!r}")

    @property
    def run_module(self) -> str:
        return self.run.split(":", 1)[0]
