"""The README's layout table names exactly the modules that exist (a new module, or a moved one, updates it)."""

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_layout_table_matches_the_modules():
    text = (ROOT / "README.md").read_text()
    table = text[text.index("## Layout") :].split("\n\n")[1]
    rows = dict(re.findall(r"^\| `([\w/]+/)` \| (.*) \|$", table, flags=re.M))
    for folder in ("dominic_newton/", "examples/", "benchmarks/"):
        named = set(re.findall(r"`([\w/]+\.py|[\w]+/)`", rows[folder]))
        present = {p.name for p in (ROOT / folder).glob("*.py") if p.name != "__init__.py"}
        present |= {f"{p.name}/" for p in (ROOT / folder).iterdir() if (p / "__init__.py").is_file()}
        assert named == present, (folder, named ^ present)
