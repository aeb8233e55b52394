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
