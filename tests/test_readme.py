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


def test_readme_and_docs_link_only_files_of_the_repository():
    """Issue 13, defect 16: every relative link, and every named ``*.md`` file, is in the repository."""
    for doc in [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]:
        text = doc.read_text()
        for target in re.findall(r"\]\(([^)#\s]+)(?:#[^)]*)?\)", text):
            if "://" in target:
                continue
            assert (doc.parent / target).exists(), f"{doc.name} links {target}, which is not in the repository"
    readme = (ROOT / "README.md").read_text()
    for name in re.findall(r"\(`([\w./-]+\.md)`\)", readme):
        assert (ROOT / name).exists(), f"README names {name}, which is not in the repository"


def test_shipped_files_name_no_path_outside_the_repository():
    outside = re.compile(r"(?<![\w.])/(?:work|home|root|Users)/")
    for top in ("examples", "planner", "docs", "benchmarks"):
        for path in sorted((ROOT / top).rglob("*")):
            if path.suffix in {".py", ".toml", ".md", ".txt"} and path.is_file():
                for number, line in enumerate(path.read_text(errors="replace").splitlines(), start=1):
                    assert not outside.search(line), f"{path.relative_to(ROOT)}:{number}: {line.strip()}"
