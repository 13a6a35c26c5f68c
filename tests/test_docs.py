"""The documentation: every Python block of the README and of docs/ runs as printed, and the site
builds in mkdocs' strict mode (a broken link, anchor or API reference fails) with the command-line
page generated from the parsers."""

import glob
import json
import os
import re
import shutil
import subprocess
import sys

import pytest

from commands import ROOT

pytestmark = pytest.mark.slow  # builds the site and runs the pages' examples (some in subprocesses)

PAGES = ["README.md"] + sorted(os.path.relpath(p, ROOT) for p in glob.glob(os.path.join(ROOT, "docs", "*.md"))
                               if not os.path.islink(p))


def _blocks():
    """(page, index, code) of every ```python block."""
    out = []
    for page in PAGES:
        text = open(os.path.join(ROOT, page), encoding="utf-8").read()
        for i, code in enumerate(re.findall(r"```python\n(.*?)```", text, re.S)):
            out.append((page, i, code))
    return out


BLOCKS = _blocks()


def _run(page, code, capsys, tmp_path):
    """Runs one block; a block that sets JAX's device count runs in a fresh interpreter (outside
    the checkout, so that it imports the installed package as a user's would)."""
    if "use_cpu_cores(" in code:
        r = subprocess.run([sys.executable, "-P", "-c", code], capture_output=True, text=True,
                           cwd=tmp_path, timeout=600)
        assert r.returncode == 0, r.stderr[-3000:]
        return r.stdout.split()
    exec(compile(code, page, "exec"), {"__name__": "__docs__"})
    return capsys.readouterr().out.split()


def test_pages_have_their_examples():
    pages = {p for p, _, _ in BLOCKS}
    assert {"README.md", "docs/library.md", "docs/algorithm.md"} <= pages, pages


@pytest.mark.parametrize("page,index,code", BLOCKS, ids=[f"{p}:{i}" for p, i, _ in BLOCKS])
def test_python_block_runs(page, index, code, capsys, tmp_path):
    printed = _run(page, code, capsys, tmp_path)
    if "blended_q(jnp.array([1.0, 2.0, 3.0]), jnp.array([5.0, 4.0, 3.0, 2.0]), 0.99, 0.5)" in code:
        from test_blend import eq9_brute_force
        want = eq9_brute_force([1.0, 2.0, 3.0], [5.0, 4.0, 3.0, 2.0], 0.99, 0.5)
        assert abs(float(printed[-1]) - want) < 1e-4  # the printed blended_q is eq. 9's value
    if "class Cart1D(Env)" in code:
        out = " ".join(printed)
        assert "(2, 3, 4) [ 0 100 200]" in out
        rewards = [float(x) for x in re.findall(r"-?\d+\.\d+", out.split("[")[-1])]
        assert len(rewards) == 3 and all(r < 0 for r in rewards)
        assert rewards[-1] > rewards[0]  # 200 steps of MPQ(λ) already beat the untrained start
    if "print(blended_q(costs, values, 0.99, 0.0))" in code:  # the algorithm page's limits
        assert abs(float(printed[0]) - 5.0) < 1e-6
        assert abs(float(printed[1]) - (1 + 0.99 * 2 + 0.99 ** 2 * 3 + 0.99 ** 3 * 2)) < 1e-4
    if "task.with_model_error(cartpole" in code:  # the planner's cart x 0.5, pole x 2
        assert " ".join(printed).endswith("[0.5 2. ]"), printed
    if "sharding.replicated(plan, mesh)" in code:
        assert printed[0] == "2"  # the plan really ran split over two devices


def _build(root, out):
    # not -q: mkdocs' quiet mode also stops strict mode from counting the warnings
    return subprocess.run([sys.executable, "-P", "-m", "mkdocs", "build", "--strict", "-d", str(out)],
                          capture_output=True, text=True, cwd=root, timeout=600,
                          env=dict(os.environ, NO_MKDOCS_2_WARNING="1"))


@pytest.fixture(scope="module")
def site(tmp_path_factory):
    out = tmp_path_factory.mktemp("site")
    r = _build(ROOT, out)
    assert r.returncode == 0, (r.stdout + r.stderr)[-4000:]
    return out


def test_broken_link_fails_the_build(tmp_path):
    """The build as the suite runs it refuses a page with a link to nowhere."""
    shutil.copytree(os.path.join(ROOT, "docs"), tmp_path / "docs")  # symlinks copied as files
    shutil.copy(os.path.join(ROOT, "mkdocs.yml"), tmp_path)
    for name in ("mpqjax", "experiments"):
        os.symlink(os.path.join(ROOT, name), tmp_path / name)
    with open(tmp_path / "docs" / "index.md", "a") as f:
        f.write("\nSee [the missing page](missing.md).\n")
    r = _build(tmp_path, tmp_path / "site")
    assert r.returncode != 0 and "missing.md" in r.stdout + r.stderr


def test_site_builds_strictly(site):
    for page in ("index.html", "getting-started/index.html", "REPRODUCTION/index.html",
                 "api/index.html", "cli/index.html"):
        assert (site / page).is_file(), page
    repro = (site / "REPRODUCTION" / "index.html").read_text()
    for img in re.findall(r'<img[^>]*src="([^"]+)"', repro):  # the figures travel with the site
        assert (site / "REPRODUCTION" / img).resolve().is_file(), img
    assert "def blended_q" not in (site / "api" / "index.html").read_text()  # no source shown
    assert "blended_q" in (site / "api" / "index.html").read_text()


def test_cli_page_lists_every_flag(site):
    sys.path.insert(0, os.path.join(ROOT, "docs"))
    import hooks
    html = (site / "cli" / "index.html").read_text()
    for script in ("run", "figures"):
        for parser in hooks.parsers(script):  # figures.py: every mode's
            assert f"<code>{parser.prog}</code>" in html or script == "run", parser.prog
            for action in parser._actions:
                if action.dest == "help":
                    continue
                for flag in action.option_strings:
                    assert f"<code>{flag}</code>" in html, (parser.prog, flag)


def test_rendered_tables_are_the_results_files():
    """Every table between render markers is what docs/render.py makes from its results folder
    (digests checked), so a number in the docs cannot drift from the run that made it."""
    sys.path.insert(0, os.path.join(ROOT, "docs"))
    import render
    blocks = [m for page in render.pages()
              for m in render.BLOCK.finditer(open(page, encoding="utf-8").read())]
    assert len(blocks) >= 15  # the REPRODUCTION tables, the pen and default-run tables
    for page in render.pages():
        text = open(page, encoding="utf-8").read()
        assert render.rendered(text) == text, f"{page}: run python docs/render.py"


def test_a_changed_number_is_caught(tmp_path):
    sys.path.insert(0, os.path.join(ROOT, "docs"))
    import render
    page = open(os.path.join(ROOT, "docs", "tasks.md"), encoding="utf-8").read()
    edited = page.replace("677.95", "678.95", 1)
    assert edited != page and render.rendered(edited) == page


def test_every_results_file_names_its_machine():
    """Each committed results.json and benchmark file records the CPU that made its numbers
    (from the OS since 2026-12-18; the older ones were given theirs once, from the session notes
    of the commits that made them, and say so in ``machine.cpu_recorded``)."""
    paths = (glob.glob(os.path.join(ROOT, "results", "**", "results.json"), recursive=True)
             + glob.glob(os.path.join(ROOT, "results", "benchmarks", "*.json")))
    assert len(paths) > 40
    for path in paths:
        machine = json.load(open(path)).get("machine") or {}
        assert machine.get("cpu"), f"{os.path.relpath(path, ROOT)} names no CPU"
