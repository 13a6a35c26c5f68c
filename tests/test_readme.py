"""The README's library examples run as printed (so the documented API stays true)."""

import os
import re

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def _blocks():
    text = open(os.path.join(ROOT, "README.md")).read()
    blocks = re.findall(r"```python\n(.*?)```", text, re.S)
    assert len(blocks) >= 2, "README lost its python examples"
    return blocks


def _run(code, capsys):
    exec(compile(code, "README.md", "exec"), {})
    return capsys.readouterr().out.split()


def test_readme_mppi_example_runs(capsys):
    code = next(b for b in _blocks() if "blended_q(" in b)
    printed = _run(code, capsys)
    from test_blend import eq9_brute_force
    want = eq9_brute_force([1.0, 2.0, 3.0], [5.0, 4.0, 3.0, 2.0], 0.99, 0.5)
    assert abs(float(printed[-1]) - want) < 1e-4  # the printed blended_q is eq. 9's value


def test_readme_own_env_training_example_runs(capsys):
    code = next(b for b in _blocks() if "class Cart1D(Env)" in b)
    out = " ".join(_run(code, capsys))
    assert "(2, 3, 4) [ 0 100 200]" in out
    rewards = [float(x) for x in re.findall(r"-?\d+\.\d+", out.split("[")[-1])]
    assert len(rewards) == 3 and all(r < 0 for r in rewards)
    assert rewards[-1] > rewards[0]  # 200 steps of MPQ(λ) already beat the untrained start
