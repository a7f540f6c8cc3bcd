"""Code fingerprints from source text and the static import graph.

A stage's fingerprint is the content hash of its run module and of every repo module reachable from
it through import statements (including imports inside functions, and the `__init__.py` of each
package on the way). Nothing is imported to compute it, so deciding that a stage is up to date never
loads torch or the stage's code. The engine itself (`pipeline`) is left out: its own behaviour is
versioned by `ENGINE_VERSION` in every key, so editing the CLI does not invalidate every artifact.
"""
from __future__ import annotations

import ast
import hashlib
from functools import lru_cache
from pathlib import Path

EXCLUDED_PACKAGES = ("pipeline",)


class SourceTree:
    """Resolves module names to files under one root and follows their imports."""

    def __init__(self, root: Path):
        self.root = root

    @lru_cache(maxsize=None)
    def module_file(self, module: str) -> Path | None:
        base = self.root.joinpath(*module.split("."))
        for candidate in (base / "__init__.py", base.with_suffix(".py")):
            if candidate.is_file():
                return candidate
        return None

    def _is_package(self, module: str) -> bool:
        file = self.module_file(module)
        return file is not None and file.name == "__init__.py"

    @lru_cache(maxsize=None)
    def _source(self, module: str) -> bytes:
        return self.module_file(module).read_bytes()

    @lru_cache(maxsize=None)
    def imports(self, module: str) -> tuple[str, ...]:
        """Repo modules that `module` imports, with the packages that importing them runs."""
        file = self.module_file(module)
        tree = ast.parse(self._source(module), filename=str(file))
        package = module if self._is_package(module) else module.rpartition(".")[0]
        found: list[str] = []
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                found += [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                base = self._absolute(node, package)
                found.append(base)
                found += [f"{base}.{alias.name}" for alias in node.names]
        resolved = []
        for name in found:
            parts = name.split(".")
            for i in range(1, len(parts) + 1):  # importing a.b.c runs a, a.b and a.b.c
                prefix = ".".join(parts[:i])
                if parts[0] not in EXCLUDED_PACKAGES and self.module_file(prefix):
                    resolved.append(prefix)
        return tuple(dict.fromkeys(resolved))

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
        return {
            self.module_file(name).relative_to(self.root).as_posix(): hashlib.sha256(self._source(name)).hexdigest()
            for name in self.closure(module)
        }
