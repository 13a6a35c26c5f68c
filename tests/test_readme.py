"""The README's library example runs as printed (so the documented API stays true)."""

import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def test_readme_example_runs(capsys):
    text = open(os.path.join(ROOT, "README.md")).read()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert blocks, "README has no python example"
    for code in blocks:
        exec(compile(code, "README.md", "exec"), {})
    printed = capsys.readouterr().out.split()
    from test_blend import eq9_brute_force
    want = eq9_brute_force([1.0, 2.0, 3.0], [5.0, 4.0, 3.0, 2.0], 0.99, 0.5)
    assert abs(float(printed[-1]) - want) < 1e-4  # the printed blended_q is eq. 9's value
