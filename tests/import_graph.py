"""The import graph of the package, read from the source (ast): what a module imports,
directly or through other hd2ctl modules (a package's __init__ included, as Python runs it).
Used by the import-wall tests (tests/unit/test_model_free_boundary.py,
tests/unit/test_import_walls.py)."""

from __future__ import annotations

import ast
from collections.abc import Sequence
from pathlib import Path

import hd2ctl

PACKAGE_ROOT = Path(hd2ctl.__file__).parent
SRC_ROOT = PACKAGE_ROOT.parent


def module_name(path: Path, src_root: Path = SRC_ROOT) -> str:
    rel = path.relative_to(src_root).with_suffix("")
    parts = rel.parts[:-1] if rel.name == "__init__" else rel.parts
    return ".".join(parts)


def imported_modules(source: str, module: str, is_package: bool = False) -> set[str]:
    """Every module name that ``source`` (the text of ``module``) imports, resolved."""
    found: set[str] = set()
    package = module if is_package else module.rpartition(".")[0]
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base_parts = package.split(".")
                base_parts = base_parts[: len(base_parts) - (node.level - 1)]
                base = ".".join(base_parts)
                target = f"{base}.{node.module}" if node.module else base
            else:
                target = node.module or ""
            found.add(target)
            found.update(f"{target}.{alias.name}" for alias in node.names)  # from pkg import mod
        elif (
            isinstance(node, ast.Call)
            and node.args
            and isinstance(node.args[0], ast.Constant)
            and isinstance(node.args[0].value, str)
            and (
                (isinstance(node.func, ast.Attribute) and node.func.attr == "import_module")
                or (
                    isinstance(node.func, ast.Name)
                    and node.func.id in ("__import__", "import_module")
                )
            )
        ):
            found.add(node.args[0].value)
    return found


def is_forbidden(name: str, forbidden: Sequence[str]) -> bool:
    """``name`` is one of the ``forbidden`` modules or inside one."""
    return any(name == f or name.startswith(f + ".") for f in forbidden)


def hd2ctl_file(name: str, src_root: Path = SRC_ROOT) -> Path | None:
    rel = Path(*name.split("."))
    for candidate in (src_root / rel.with_suffix(".py"), src_root / rel / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def violations(
    start: Path, src_root: Path = SRC_ROOT, forbidden: Sequence[str] = ("hd2ctl.robot",)
) -> list[str]:
    """Import chains from ``start`` that reach a ``forbidden`` module, following the hd2ctl
    modules it imports."""
    bad: list[str] = []
    seen: set[Path] = set()
    stack: list[tuple[Path, tuple[str, ...]]] = [(start, (module_name(start, src_root),))]
    while stack:
        path, chain = stack.pop()
        if path in seen:
            continue
        seen.add(path)
        names = imported_modules(
            path.read_text(encoding="utf-8"),
            module_name(path, src_root),
            path.name == "__init__.py",
        )
        for name in sorted(names):
            if is_forbidden(name, forbidden):
                bad.append(" -> ".join((*chain, name)))
            elif name == "hd2ctl" or name.startswith("hd2ctl."):
                # importing a.b.c runs a/__init__, a/b/__init__ and a/b/c: follow them all
                parts = name.split(".")
                for depth in range(1, len(parts) + 1):
                    target = hd2ctl_file(".".join(parts[:depth]), src_root)
                    if target is not None:
                        stack.append((target, (*chain, ".".join(parts[:depth]))))
    return bad
