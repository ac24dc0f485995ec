"""Shared by the layout tests: which imports of a module are optional (guarded by `except ImportError`)."""

from __future__ import annotations

import ast


def optional_import_lines(tree: ast.AST) -> set[int]:
    """Lines of imports inside a try whose handler catches ImportError (an optional dependency)."""
    lines = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Try) and any(handler.type is not None and "ImportError" in ast.unparse(handler.type) for handler in node.handlers):
            lines |= {inner.lineno for statement in node.body for inner in ast.walk(statement) if isinstance(inner, (ast.Import, ast.ImportFrom))}
    return lines
