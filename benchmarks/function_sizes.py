"""The largest functions and classes of some paths at a commit (lines, docstrings included).

Usage: ``python benchmarks/function_sizes.py REV PATH [PATH ...] [--top N]``, e.g.
``python benchmarks/function_sizes.py HEAD aemot_core/kernel aemot_core/tracker.py services/tracker``
(issue #12's before/after list of the largest functions).
"""

from __future__ import annotations

import argparse
import ast
import subprocess


def sizes(rev: str, paths: list[str]) -> list[tuple[int, str, str, str]]:
    """(lines, file, name, 'F' function / 'C' class) of every def and class under ``paths``."""
    files = subprocess.run(["git", "ls-tree", "-r", "--name-only", rev, "--", *paths],
                           capture_output=True, text=True, check=True).stdout.split()
    rows = []
    for f in files:
        if not f.endswith(".py"):
            continue
        src = subprocess.run(["git", "show", f"{rev}:{f}"], capture_output=True, text=True,
                             check=True).stdout
        for node in ast.walk(ast.parse(src)):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
                kind = "C" if isinstance(node, ast.ClassDef) else "F"
                rows.append((node.end_lineno - node.lineno + 1, f, node.name, kind))
    return sorted(rows, reverse=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("rev")
    ap.add_argument("paths", nargs="+")
    ap.add_argument("--top", type=int, default=8)
    a = ap.parse_args()
    for n, f, name, kind in sizes(a.rev, a.paths)[:a.top]:
        print(f"{n:5d}  {kind}  {f}: {name}")


if __name__ == "__main__":
    main()
