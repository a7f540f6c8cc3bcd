"""The run section: what was built, from which code and commit, on which machine, when and for how long,
and how each artifact stands against graspline.lock — facts of this build (the page's `run_facts`)."""
from __future__ import annotations

import hashlib
import json
import subprocess
import time

from pipeline import lockfile
from pipeline.build import cpu_model, host
from pipeline.registry import REPO_ROOT
from stages.report.page import Html, Section, missing, number, paragraph, table
from stages.report.upstream import Upstream


def code_fingerprint(manifest: dict) -> str:
    """One hash of the source files the stage's key holds (path → sha256)."""
    code = manifest.get("components", {}).get("code", {})
    return hashlib.sha256(json.dumps(code, sort_keys=True).encode()).hexdigest()[:12]


def git_commit() -> str:
    """HEAD of the checkout the code runs from, "+ uncommitted changes" when tracked files differ."""
    try:
        head = subprocess.run(["git", "-C", str(REPO_ROOT), "rev-parse", "HEAD"], capture_output=True, text=True,
                              timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(REPO_ROOT), "status", "--porcelain", "--untracked-files=no"],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown (not a git checkout)"
    return head + (" + uncommitted changes" if dirty else "")


def run_section(ups: dict[str, Upstream], stages: tuple[str, ...], profile: str) -> Section:
    section = Section("run")
    machine = host()
    durations = [u.timing("duration_s") for u in ups.values() if u.timing("duration_s") is not None]
    section.add(table(["", ""], [
        ["profile", profile],
        ["git commit", git_commit()],
        ["report built", time.strftime("%Y-%m-%d %H:%M:%S %z")],
        ["machine (this report's build)", f"{machine['cpu_model']}, {machine['cpus']} cores, {machine['platform']}"],
        ["stages' build time, summed", number(sum(durations) / 60 if durations else None, "{:.1f} min")],
    ], "this build"))
    locked = lockfile.read(REPO_ROOT / lockfile.LOCK_FILE).get(profile, {})
    rows = [_stage_row(name, ups.get(name), locked) for name in stages]
    section.add(table(["stage", "key", "code", "started", "took", "threads / workers", "machine",
                       f"against {lockfile.LOCK_FILE}"], rows, "every stage"))
    section.add(paragraph("“against graspline.lock”: graspline status --against-lock as it stood when this page "
                          "was built; “code”: one hash of the source files in the stage's key"))
    return section


def _stage_row(name: str, up: Upstream | None, locked: dict) -> list:
    if up is None:
        return [name, *[missing("not run")] * 7]
    manifest = up.manifest
    # the upstream stages' artifacts hold no run facts: their whole bytes are digested
    said = lockfile.verdict(locked.get(name), up.artifact.key, manifest, (), cpu_model())
    cpu = manifest.get("host", {})
    return [name, Html(f"<code>{up.artifact.key}</code>"), Html(f"<code>{code_fingerprint(manifest)}</code>"),
            up.timing("started") or missing(), number(up.timing("duration_s"), "{:.1f} s"),
            f"{up.timing('threads')} / {up.timing('workers')}", f"{cpu.get('cpu_model', '?')} ({cpu.get('cpus', '?')})",
            said]
