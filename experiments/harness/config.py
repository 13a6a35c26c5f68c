"""A run's settings as one frozen, typed record: ``RunConfig``.

run.py's flags and a figure's program settings are parsed and checked on an argparse namespace
(``cli.resolve`` fills the task's defaults into it); ``freeze`` then makes the ``RunConfig``
that everything after the checks reads: the runner, the reports, results.json's ``"config"``
and every checkpoint's progress record (``progress.new_progress``), under ``"config"`` with the
record's ``"format"`` = ``SCHEMA``. ``--resume`` reads it back with ``load``, the one place that
knows older records (``migrate``), so no other code guesses at fields a run may lack.

Schema versions of the progress record:

1. no ``"format"`` field; the settings under ``"args"`` (``vars()`` of run.py's namespace);
2. ``"format": 2``, still ``"args"``; runs from before --physics have physics None (they all
   ran on MJX), runs from before --ensemble have no ensemble (one network; five heads for the
   adaptive λ, which came with it), runs from before a flag existed lack it (its default);
3. ``"config"``: ``RunConfig.to_dict()``, every field present and typed.

No JAX here: the scripts import it before their input is checked.
"""

from __future__ import annotations

import dataclasses
from typing import Any, Optional, Union, get_args, get_origin, get_type_hints

from harness.cli import build_parser
from harness.errors import UsageError

SCHEMA = 3


@dataclasses.dataclass(frozen=True)
class RunConfig:
    """Every setting of one run (run.py's flags, dest names), task defaults filled in.

    The experiment: task, backend, methods, sizes, the traced floats' values (λ0, λF, β, γ, b,
    learning rate: one grid point's; a figure's program carries its grid beside it), the
    Q-learning options and PPO's budget. The session: output folder, devices, display and the
    multi-process layout it started with (``processes``, ``trajectory_rows``: a resume must
    repeat them, as its checkpoints hold that split).
    """

    env: str
    physics: str
    methods: tuple[str, ...]
    steps: int
    seeds: int
    seed: int
    eval_every: int
    eval_episodes: int
    episode_length: int
    lambda_0: float
    lambda_final: float
    horizon: int
    particles: int
    iterations: int
    variance: float
    temperature: float
    discount: float
    bias: float
    lr: float
    batch_size: int
    buffer_size: int
    updates_per_step: int
    normalize_obs: bool
    lambda_rule: str
    ensemble: int
    exact_targets: bool
    ppo_steps: int
    ppo_eval_every: int
    ppo_preset: str
    out: Optional[str] = None
    devices: Optional[int] = None
    no_progress: bool = False
    tensorboard: bool = False
    keep_q_history: bool = False
    coordinator: Optional[str] = None
    num_processes: Optional[int] = None
    process_id: Optional[int] = None
    processes: int = 1
    trajectory_rows: int = 1
    pessimistic_q: bool = False  # Q-learning options, last: records from before them lack them
    clip_q: bool = False

    def __post_init__(self):
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            object.__setattr__(self, f.name, _coerce(f.name, value, _HINTS[f.name]))

    def replace(self, **changes) -> "RunConfig":
        return dataclasses.replace(self, **changes)

    def to_dict(self) -> dict:
        """JSON-ready: methods as a list, every field present."""
        d = dataclasses.asdict(self)
        d["methods"] = list(self.methods)
        return d


_HINTS = get_type_hints(RunConfig)
FIELDS = tuple(f.name for f in dataclasses.fields(RunConfig))


def _coerce(name: str, value: Any, hint: Any) -> Any:
    """``value`` as the field's type (an int where a float is declared becomes that float; a
    list of methods a tuple); anything else is a programming error: TypeError naming it."""
    optional = get_origin(hint) is Union and type(None) in get_args(hint)
    if value is None:
        if optional:
            return None
        raise TypeError(f"RunConfig.{name} is None; it must be set (cli.resolve fills it)")
    base = next(a for a in get_args(hint) if a is not type(None)) if optional else hint
    if get_origin(base) is tuple:
        if isinstance(value, str):
            value = value.split(",")
        if not all(isinstance(v, str) for v in value):
            raise TypeError(f"RunConfig.{name} must be strings, got {value!r}")
        return tuple(value)
    if base is float and isinstance(value, (int, float)) and not isinstance(value, bool):
        return float(value)
    if base is int and isinstance(value, int) and not isinstance(value, bool):
        return value
    if base in (str, bool) and isinstance(value, base):
        return value
    raise TypeError(f"RunConfig.{name} must be {getattr(base, '__name__', base)}, got {value!r}")


def freeze(args: Any) -> RunConfig:
    """The RunConfig of a checked namespace (``cli.resolve`` has filled every default);
    ``resume`` (a flag, not a setting) is left out."""
    given = {k: v for k, v in vars(args).items() if k != "resume"}
    unknown = sorted(set(given) - set(FIELDS))
    if unknown:  # a flag added to the parser but not here
        raise TypeError(f"RunConfig has no field for {', '.join(unknown)}")
    return RunConfig(**given)


def migrate(prog: dict) -> dict:
    """A progress record of any schema, as schema ``SCHEMA`` (a new dict; ``prog`` unchanged).

    Raises UsageError for a record of a newer schema than this code's. Fields a record of
    schema 1 or 2 lacks take the value that run ran with: physics "mjx", ensemble 1 (5 with
    the adaptive λ), any later flag its default; fields it has that are gone are dropped.
    """
    version = prog.get("format", 1)
    if not isinstance(version, int) or version > SCHEMA:
        raise UsageError(f"its checkpoints were written by a newer mpqjax (progress format "
                         f"{version}; this one reads up to {SCHEMA}): resume it with that version")
    if version == SCHEMA:
        return dict(prog)
    old = dict(prog["args"])
    if old.get("physics") is None:  # before --physics every run was MJX
        old["physics"] = "mjx"
    if old.get("ensemble") is None:
        old["ensemble"] = 5 if old.get("lambda_rule") == "adaptive" else 1
    if old.get("ppo_preset") is None:  # before presets PPO ran with the mpqjax settings
        old["ppo_preset"] = "mpqjax"
    fields = {f.name: f for f in dataclasses.fields(RunConfig)}
    defaults = vars(build_parser().parse_args([]))  # today's defaults of the later flags
    config = {k: old[k] if k in old else (defaults[k] if k in defaults
                                          else fields[k].default) for k in FIELDS}
    try:
        config = RunConfig(**config).to_dict()
    except TypeError as e:
        raise UsageError(f"its progress record (format {version}) cannot be read: {e}") from None
    new = {k: v for k, v in prog.items() if k != "args"}
    new.update(format=SCHEMA, config=config)
    return new


def load(prog: dict) -> RunConfig:
    """The RunConfig of a progress record of any schema (``migrate``)."""
    return RunConfig(**migrate(prog)["config"])
