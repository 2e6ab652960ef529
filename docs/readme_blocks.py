"""Keep the README's copies of program output equal to the files they were copied from.

A block in README.md that copies a file is marked by a comment on the line before it::

    <!-- copied from docs/results/demo/demo.txt -->
    ```
    ...the file's text...
    ```

``python docs/readme_blocks.py`` (``make docs-check``) exits 1 and shows a diff when a
marked block differs from its file, names a missing file, or finds no marked block.
``--write`` rewrites the blocks from the files. ``--from-demo runs/demo`` first copies
the tables a finished ``vinelpr demo`` wrote (``runs/demo/tables/*.txt``) into
``docs/results/demo/``, the committed results of seed 0, and then rewrites the blocks.
"""

from __future__ import annotations

import argparse
import difflib
import re
import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARKER = re.compile(r"^<!-- copied from (?P<path>\S+) -->\s*$")
COMMITTED_DEMO = Path("docs/results/demo")


@dataclass(frozen=True)
class Block:
    """A marked block: the file it copies and the line span of its text in the README."""

    source: Path
    first: int
    """Index of the first line inside the fence."""
    end: int
    """Index of the closing fence."""


def find_blocks(lines: list[str]) -> list[Block]:
    """Every fenced block that follows a ``<!-- copied from PATH -->`` line."""
    blocks = []
    for index, line in enumerate(lines):
        match = MARKER.match(line)
        if not match:
            continue
        fence = index + 1
        if fence >= len(lines) or not lines[fence].startswith("```"):
            raise ValueError(f"README line {index + 1}: the marker is not followed by a ``` fence")
        end = next((k for k in range(fence + 1, len(lines)) if lines[k] == "```"), None)
        if end is None:
            raise ValueError(f"README line {fence + 1}: the fenced block is never closed")
        blocks.append(Block(Path(match["path"]), fence + 1, end))
    return blocks


def check(readme: Path, root: Path) -> list[str]:
    """Problems found (empty when every marked block equals its file)."""
    lines = readme.read_text(encoding="utf-8").splitlines()
    try:
        blocks = find_blocks(lines)
    except ValueError as error:
        return [str(error)]
    if not blocks:
        return [f"{readme.name}: no '<!-- copied from PATH -->' block found"]
    problems = []
    for block in blocks:
        source = root / block.source
        if not source.is_file():
            problems.append(f"{block.source}: missing (copied at README line {block.first})")
            continue
        expected = source.read_text(encoding="utf-8").splitlines()
        shown = lines[block.first : block.end]
        if shown != expected:
            diff = difflib.unified_diff(
                expected, shown, str(block.source), f"README.md line {block.first}", lineterm=""
            )
            problems.append("\n".join(diff))
    return problems


def write(readme: Path, root: Path) -> int:
    """Rewrite every marked block from its file; returns how many changed."""
    lines = readme.read_text(encoding="utf-8").splitlines()
    changed = 0
    for block in reversed(find_blocks(lines)):
        expected = (root / block.source).read_text(encoding="utf-8").splitlines()
        if lines[block.first : block.end] != expected:
            lines[block.first : block.end] = expected
            changed += 1
    readme.write_text("\n".join(lines) + "\n", encoding="utf-8")
    return changed


def copy_demo_tables(demo: Path, root: Path) -> list[Path]:
    """Copy ``<demo>/tables/*.txt`` into the committed ``docs/results/demo/``."""
    tables = sorted((demo / "tables").glob("*.txt"))
    if not tables:
        raise FileNotFoundError(f"{demo}/tables holds no *.txt: run `vinelpr demo` first")
    target = root / COMMITTED_DEMO
    target.mkdir(parents=True, exist_ok=True)
    return [Path(shutil.copyfile(table, target / table.name)) for table in tables]


def main(argv: list[str] | None = None) -> int:
    """Check (default) or rewrite the README's copied blocks."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--readme", type=Path, default=ROOT / "README.md")
    parser.add_argument("--root", type=Path, default=ROOT, help="paths are relative to it")
    parser.add_argument("--write", action="store_true", help="rewrite blocks from their files")
    parser.add_argument("--from-demo", type=Path, help="copy a demo's tables/ first, then write")
    args = parser.parse_args(argv)
    if args.from_demo is not None:
        for path in copy_demo_tables(args.from_demo, args.root):
            print(f"copied {path.relative_to(args.root)}")
        args.write = True
    if args.write:
        print(f"{write(args.readme, args.root)} block(s) rewritten in {args.readme.name}")
    problems = check(args.readme, args.root)
    for problem in problems:
        print(problem, file=sys.stderr)
    if problems:
        print(
            f"{args.readme.name}: {len(problems)} copied block(s) differ from their files; "
            "after a new `make demo`: python docs/readme_blocks.py --from-demo runs/demo",
            file=sys.stderr,
        )
        return 1
    print(f"{args.readme.name}: every copied block matches its file")
    return 0


if __name__ == "__main__":
    sys.exit(main())
