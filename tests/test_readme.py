"""The README's Python example runs as written."""

import os
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_readme_python_example_runs(tmp_path):
    text = (ROOT / "README.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert blocks, "the README has no Python example"
    cwd = os.getcwd()
    os.chdir(ROOT)
    try:
        code = blocks[0].replace('"out/fig1e"', repr(str(tmp_path / "fig1e")))
        namespace: dict = {}
        exec(compile(code, "README.md", "exec"), namespace)
    finally:
        os.chdir(cwd)
    assert namespace["F"].shape == (2, 2)
    assert namespace["result"].positions.shape == (2001, 6, 2)
    assert namespace["est"].success
    assert (tmp_path / "fig1e" / "result.npz").exists()
