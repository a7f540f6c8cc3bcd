"""Code fingerprints from source text and the static import graph.

A stage's fingerprint is the content hash of its run module and of every repo module reachable from
it through import statements (including imports inside functions, and the `__init__.py` of each
package on the way), and the installed version of every third-party distribution those modules
import. Nothing is imported to compute it, so deciding that a stage is up to date never loads torch
or the stage's code. The engine itself (`pipeline`) is left out: its own behaviour is versioned by
`ENGINE_VERSION` in every key, so editing the CLI does not invalidate every artifact.

Parsing every module's imports on every run would dominate a no-op, so each module's source hash
and imports are cached by (path, size, mtime_ns, inode), as external inputs are; the map from import
names to installed distributions is cached by the state of the site-packages folders.
"""
from __future__ import annotations

import ast
import hashlib
import json
import os
import sys
from functools import lru_cache
from pathlib import Path

from pipeline.hashing import save_cache

EXCLUDED_PACKAGES = ("pipeline",)
NOT_INSTALLED = "not installed"


class SourceTree:
    """Resolves module names to files under one root and follows their imports.

    cache: a JSON file for the per-module and per-distribution caches (None: no cache).
    """

    def __init__(self, root: Path, cache: Path | None = None):
        self.root = root
        self.cache_path = cache
        self.dirty = False
        self._cache = _load_json(cache) if cache else {}
        self._modules: dict = self._cache.setdefault("modules", {})
        self._versions = _DistributionVersions(self._cache.setdefault("distributions", {}), self._mark_dirty)

    def _mark_dirty(self) -> None:
        self.dirty = True

    @lru_cache(maxsize=None)  # noqa: B019 - one SourceTree per process; its modules do not change during a run
    def module_file(self, module: str) -> Path | None:
        base = self.root.joinpath(*module.split("."))
        for candidate in (base / "__init__.py", base.with_suffix(".py")):
            if candidate.is_file():
                return candidate
        return None

    def _is_package(self, module: str) -> bool:
        file = self.module_file(module)
        return file is not None and file.name == "__init__.py"

    @lru_cache(maxsize=None)  # noqa: B019 - see module_file
    def _scan(self, module: str) -> tuple[str, tuple[str, ...]]:
        """(sha256 of the module's source, the absolute names its import statements name), cached by stat."""
        file = self.module_file(module)
        st = file.stat()
        stamp = [st.st_size, st.st_mtime_ns, st.st_ino]
        entry = self._modules.get(str(file))
        if entry and entry[:3] == stamp:
            return entry[3], tuple(entry[4])
        source = file.read_bytes()
        names = self._imported_names(module, source, file)
        digest = hashlib.sha256(source).hexdigest()
        self._modules[str(file)] = stamp + [digest, list(names)]
        self.dirty = True
        return digest, names

    def _imported_names(self, module: str, source: bytes, file: Path) -> tuple[str, ...]:
        tree = ast.parse(source, filename=str(file))
        package = module if self._is_package(module) else module.rpartition(".")[0]
        found: list[str] = []
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                found += [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = self._absolute(node, package)
                found.append(base)
                found += [f"{base}.{alias.name}" for alias in node.names]
            elif _is_find_spec(node):  # a package located without importing it (its data files are used)
                found.append(node.args[0].value)
        return tuple(dict.fromkeys(name for name in found if name))

    @lru_cache(maxsize=None)  # noqa: B019 - see module_file
    def imports(self, module: str) -> tuple[str, ...]:
        """Repo modules that `module` imports, with the packages that importing them runs."""
        resolved = []
        for name in self._scan(module)[1]:
            parts = name.split(".")
            for i in range(1, len(parts) + 1):  # importing a.b.c runs a, a.b and a.b.c
                prefix = ".".join(parts[:i])
                if parts[0] not in EXCLUDED_PACKAGES and self.module_file(prefix):
                    resolved.append(prefix)
        return tuple(dict.fromkeys(resolved))

    def _third_party(self, module: str) -> set[str]:
        """Top-level names of the non-repo, non-standard-library modules that `module` imports."""
        tops = {name.split(".")[0] for name in self._scan(module)[1]}
        return {top for top in tops
                if top not in sys.stdlib_module_names and top not in EXCLUDED_PACKAGES and not self.module_file(top)}

    @staticmethod
    def _absolute(node: ast.ImportFrom, package: str) -> str:
        if not node.level:
            return node.module or ""
        parts = package.split(".")
        base = parts[: len(parts) - node.level + 1]
        return ".".join(base + ([node.module] if node.module else []))

    def closure(self, module: str) -> list[str]:
        """`module`, its parent packages, and everything they import, transitively."""
        parts = module.split(".")
        todo = [".".join(parts[:i]) for i in range(1, len(parts) + 1)]
        seen: set[str] = set()
        while todo:
            name = todo.pop()
            if name in seen or not self.module_file(name):
                continue
            seen.add(name)
            todo.extend(self.imports(name))
        return sorted(seen)

    def fingerprint(self, module: str) -> dict[str, str]:
        """{repo-relative path: sha256 of its source} for the closure of `module`."""
        return {self.module_file(name).relative_to(self.root).as_posix(): self._scan(name)[0]
                for name in self.closure(module)}

    def libraries(self, module: str) -> dict[str, str]:
        """{distribution: installed version} of every third-party package the closure of `module`
        imports (an import that no installed distribution provides: {import name: "not installed"})."""
        tops = set().union(*(self._third_party(name) for name in self.closure(module)))
        return dict(sorted(pair for top in tops for pair in self._versions.of(top)))

    def save(self) -> None:
        if not (self.dirty and self.cache_path):
            return
        save_cache(self.cache_path, self._cache)
        self.dirty = False


class _DistributionVersions:
    """Import name -> (distribution, version), from package metadata, never importing the package.

    `importlib.metadata.packages_distributions()` reads every installed distribution's metadata
    (about a second), so its answers are kept until a site-packages folder changes (installing,
    upgrading or removing a package rewrites the folder's entries, which moves its mtime).
    """

    def __init__(self, cache: dict, on_change):
        self.cache = cache
        self.on_change = on_change
        self._map = None
        self._checked = False

    def of(self, top: str) -> list[list[str]]:
        if not self._checked:
            self._checked = True
            self._drop_if_environment_changed()
        names = self.cache["names"]
        if top not in names:
            names[top] = self._lookup(top)
            self.on_change()
        return names[top]

    def _drop_if_environment_changed(self) -> None:
        environment = [[p, st.st_mtime_ns, st.st_ino] for p in sys.path
                       if p.endswith(("site-packages", "dist-packages")) and (st := _stat_dir(p)) is not None]
        if self.cache.get("environment") != environment:
            self.cache.clear()
            self.cache.update(environment=environment, names={})
            self.on_change()

    def _lookup(self, top: str) -> list[list[str]]:
        """[[distribution, version], ...] of the distributions that provide import name `top` (two can:
        `mujoco` comes with mujoco and mujoco-studio). Extension modules may be missing from the
        metadata's map; then a distribution of the import's own name is looked for."""
        from importlib.metadata import PackageNotFoundError, packages_distributions, version

        if self._map is None:
            self._map = packages_distributions()
        found = []
        for dist in dict.fromkeys(self._map.get(top) or [top, top.replace("_", "-")]):
            try:
                found.append([dist, version(dist)])
            except PackageNotFoundError:
                continue
        return sorted(found) or [[top, NOT_INSTALLED]]


def _is_find_spec(node) -> bool:
    return (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None)) == "find_spec"
            and len(node.args) == 1 and isinstance(node.args[0], ast.Constant) and isinstance(node.args[0].value, str))


def _stat_dir(path: str):
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st if os.path.isdir(path) else None


def _load_json(path: Path) -> dict:
    try:
        data = json.loads(path.read_text())
    except (FileNotFoundError, ValueError):
        return {}
    return data if isinstance(data, dict) else {}
