"""mkdocs hook: the command-line reference is generated from the scripts' own parsers.

A page line ``<!-- argparse: run -->`` (or ``figures``) becomes the usage line and a table of
every flag of ``experiments/run.py`` (``figures.py``) with its default and help text, so the
documentation cannot drift from ``--help``. The parsers are read without importing JAX.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import re
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EXPERIMENTS = os.path.join(ROOT, "experiments")
MARKER = re.compile(r"^<!-- argparse: (\w+) -->$", re.M)


def parsers(script: str) -> list:
    """The argparse parsers of ``experiments/<script>.py``: one, or one per mode."""
    module = _module(script)
    if hasattr(module, "build_parsers"):
        return list(module.build_parsers().values())
    return [module.build_parser()]


def _module(script: str):
    """``experiments/<script>.py`` as a module (its parsers load no JAX)."""
    if EXPERIMENTS not in sys.path:
        sys.path.insert(0, EXPERIMENTS)
    if script == "run":
        from harness import cli
        return cli
    spec = importlib.util.spec_from_file_location(f"_docs_{script}",
                                                  os.path.join(EXPERIMENTS, f"{script}.py"))
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _cell(text: str) -> str:
    text = " ".join(str(text).split())
    for c in "|[]":  # a table cell; brackets would read as Markdown links
        text = text.replace(c, "\\" + c)
    return text


def _default(action: argparse.Action) -> str:
    if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)):
        return "off"
    if action.default in (None, argparse.SUPPRESS) or action.default == []:
        return ""
    return f"`{action.default}`"


def render(script: str) -> str:
    """The usage block and flag table of one script (of each of its modes, for a script with
    ``build_parsers``), as Markdown."""
    found = parsers(script)
    if len(found) == 1:
        return _table(found[0])
    return "\n".join(f"### `{p.prog}`\n\n" + _table(p) for p in found)


def _table(p: argparse.ArgumentParser) -> str:
    usage = p.format_usage().strip()
    rows = ["| flag | default | meaning |", "| --- | --- | --- |"]
    for a in p._actions:
        if isinstance(a, argparse._HelpAction):
            continue
        names = ", ".join(f"`{o}`" for o in a.option_strings) or f"`{a.dest}` (positional)"
        if a.metavar and a.option_strings:
            names += f" {_cell(a.metavar) if isinstance(a.metavar, str) else ''}"
        choices = f" One of: {', '.join(map(str, a.choices))}." if a.choices else ""
        help_text = a.help % dict(vars(a), prog=p.prog) if a.help else ""  # as argparse does
        rows.append(f"| {names} | {_default(a)} | {_cell(help_text)}{_cell(choices)} |")
    return (f"```text\n{usage}\n```\n\n{_cell(p.description or '')}\n\n" + "\n".join(rows) + "\n")


def on_page_markdown(markdown, page, config, files):  # mkdocs' hook signature
    return MARKER.sub(lambda m: render(m.group(1)), markdown)
