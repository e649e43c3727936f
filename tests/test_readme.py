"""The README's "Use it with..." snippets run as written (each in a fresh interpreter)."""

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SECTION = "## Use it with"


def _snippets() -> list[tuple[str, str]]:
    text = (ROOT / "README.md").read_text(encoding="utf-8")
    start = text.index(SECTION)
    end = text.find("\n## ", start + len(SECTION))
    section = text[start:end if end > 0 else None]
    blocks = []
    for m in re.finditer(r"```python\n(.*?)```", section, re.S):
        titles = re.findall(r"^\*\*([^*]+)\*\*", section[:m.start()], re.M)
        blocks.append((titles[-1].strip(" .:") if titles else f"snippet {len(blocks)}",
                       m.group(1)))
    return blocks


SNIPPETS = _snippets()


def test_the_section_has_a_snippet_per_client():
    names = " ".join(name for name, _ in SNIPPETS)
    for client in ("stable-baselines3", "sb3-contrib", "rl_zoo3", "TorchRL", "Minari",
                   "Tianshou"):
        assert client in names, client


@pytest.mark.parametrize("name,code", SNIPPETS, ids=[n for n, _ in SNIPPETS])
def test_snippet_runs(name, code, tmp_path):
    result = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True,
                            text=True, timeout=300)
    assert result.returncode == 0, f"{name}:\n{result.stderr[-3000:]}"
