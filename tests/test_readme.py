"""The README's Python quickstart runs as written."""

import re
from pathlib import Path

README = Path(__file__).resolve().parents[1] / "README.md"


def test_quickstart_runs(capsys):
    blocks = re.findall(r"```python\n(.*?)```", README.read_text(), flags=re.S)
    assert blocks, "no python block in README.md"
    exec(compile(blocks[0], "README quickstart", "exec"), {})
    first = capsys.readouterr().out.split()[0]
    assert float(first) < 1e-10  # the reconstruction error it prints


def test_stub_names_match_the_extension():
    """_core.pyi declares what _core has: every public class, method and property."""
    import ast

    import wfrecon._core as core

    stub = ast.parse((README.parent / "python" / "wfrecon" / "_core.pyi").read_text())
    for node in stub.body:
        if isinstance(node, ast.ClassDef) and node.name != "MemoryLimitError":
            cls = getattr(core, node.name)
            declared = {f.name for f in node.body if isinstance(f, ast.FunctionDef) and not f.name.startswith("__")}
            actual = {n for n in dir(cls) if not n.startswith("_")}
            assert declared == actual, (node.name, declared ^ actual)
