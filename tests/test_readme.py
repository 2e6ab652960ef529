"""The README's copies of printed output equal the committed files they come from
(``docs/readme_blocks.py``, also ``make docs-check``), and the check fails when not."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

REPO = Path(__file__).parents[1]
CHECKER = REPO / "docs" / "readme_blocks.py"


def _check(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, str(CHECKER), *args], capture_output=True, text=True, check=False
    )


def test_every_copied_block_of_the_readme_matches_its_committed_file() -> None:
    done = _check()
    assert done.returncode == 0, done.stdout + done.stderr
    readme = (REPO / "README.md").read_text(encoding="utf-8")
    for name in ("demo.txt", "epochs.txt", "evaluate_fused.txt"):
        assert f"<!-- copied from docs/results/demo/{name} -->" in readme


def test_a_changed_number_or_a_missing_file_fails_the_check(tmp_path: Path) -> None:
    (tmp_path / "docs" / "results" / "demo").mkdir(parents=True)
    table = tmp_path / "docs" / "results" / "demo" / "demo.txt"
    table.write_text("sensor  none\nlivox   20.05 / 41.46\n", encoding="utf-8")
    readme = tmp_path / "README.md"
    good = (
        "# x\n\n<!-- copied from docs/results/demo/demo.txt -->\n"
        "```\nsensor  none\nlivox   20.05 / 41.46\n```\n"
    )
    readme.write_text(good, encoding="utf-8")
    assert _check("--readme", str(readme), "--root", str(tmp_path)).returncode == 0
    readme.write_text(good.replace("20.05", "50.96"), encoding="utf-8")
    done = _check("--readme", str(readme), "--root", str(tmp_path))
    assert done.returncode == 1 and "-livox   20.05 / 41.46" in done.stderr
    assert "+livox   50.96 / 41.46" in done.stderr
    # --write restores the block from its file
    assert _check("--readme", str(readme), "--root", str(tmp_path), "--write").returncode == 0
    assert readme.read_text(encoding="utf-8") == good
    table.unlink()
    done = _check("--readme", str(readme), "--root", str(tmp_path))
    assert done.returncode == 1 and "docs/results/demo/demo.txt: missing" in done.stderr
    readme.write_text("# nothing copied\n", encoding="utf-8")
    assert "no '<!-- copied from" in _check("--readme", str(readme)).stderr


def test_from_demo_copies_the_printed_tables_and_rewrites_the_blocks(tmp_path: Path) -> None:
    demo = tmp_path / "runs" / "demo" / "tables"
    demo.mkdir(parents=True)
    (demo / "demo.txt").write_text("new table\n", encoding="utf-8")
    readme = tmp_path / "README.md"
    readme.write_text("<!-- copied from docs/results/demo/demo.txt -->\n```\nold\n```\n")
    done = _check("--readme", str(readme), "--root", str(tmp_path), "--from-demo", str(demo.parent))
    assert done.returncode == 0, done.stderr
    assert (tmp_path / "docs" / "results" / "demo" / "demo.txt").read_text() == "new table\n"
    assert "```\nnew table\n```" in readme.read_text()
