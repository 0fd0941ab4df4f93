"""The README's example runs as written (a user's first ten lines must not rot)."""
from __future__ import annotations

import re
from pathlib import Path

README = Path(__file__).resolve().parent.parent / "README.md"


def test_the_readme_example_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert len(blocks) == 1, "the README shows one Python example"
    namespace: dict = {}
    exec(compile(blocks[0], str(README), "exec"), namespace)
    D = namespace["D"]
    assert D.dims == ("task", "task_other") and D.shape == (5, 5)
    assert (D.values.diagonal() == 0).all() and (D.values[~__import__("numpy").eye(5, dtype=bool)] > 0).all()
    assert "FullReach" in capsys.readouterr().out
