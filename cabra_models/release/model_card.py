"""Model cards: a ``README.md`` for every shipped model folder, written from the folder itself.

The card is generated from the folder's ``config.json`` (model config, schedule, iteration,
evaluation), ``history.json`` and ``manifest.json`` (checksums), so it cannot drift from what
ships: the ship commands write it, :func:`write_model_card` rewrites it, and a test regenerates
each shipped card and compares.

Example
-------
>>> from cabra_models.persistence.zoo import STUDENT_DIR
>>> card = model_card(STUDENT_DIR)
>>> card.splitlines()[0]
'# Model card: student (`data/student`)'
>>> "## Checksums" in card and "weights.safetensors" in card
True
"""
from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

from cabra_models.networks.student import StudentConfig
from cabra_models.persistence.checkpoint import atomic_write_bytes
from cabra_models.training.recipes import DEPARTURES, recipe, recipe_names
from cabra_models.training.student import StudentTrainConfig
from cabra_models.training.teacher import TeacherTrainConfig

__all__ = ["model_card", "recipe_of", "training_command", "write_model_card"]

_WHAT = {
    "teacher": ("Lazzari et al.'s rule-conditioned leaky softplus RNN (`cabra_models.networks.teacher.Teacher`), "
                "trained in closed loop through the two-link, six-muscle arm on the ten-task suite."),
    "student": ("The CABRA student (`cabra_models.networks.student.Student`): a CompILE-style encoder, a bank of "
                "residual adapters selected by discrete codes, and a closed-loop decoder around one shared "
                "LSTM, trained on the teacher's compound demonstrations."),
}
_USE = ("Analysis and figures of the CABRA paper's reproduction (`python -m figures.make_all`), transfer "
        "and ablation experiments, and as a starting point for further training "
        "(`python -m cabra_models ... --resume` needs the training checkpoint, not this folder). "
        "A model of motor control for research; not validated for anything else.")


def _flag(name: str, value, prefix: str = "") -> str:
    if isinstance(value, dict):
        value = ",".join(f"{k}={v}" for k, v in value.items()) or "uniform"
    return f"--{prefix}{name.replace('_', '-')} {value}"


def training_command(kind: str, train: dict, model: dict | None = None) -> str:
    """The ``python -m cabra_models train-<kind>`` command line for a schedule (and model config),
    with a flag for every field that differs from its default."""

    train_cls = {"teacher": TeacherTrainConfig, "student": StudentTrainConfig}[kind]
    train = _schedule(kind, train)
    defaults = dataclasses.asdict(train_cls())
    flags = [_flag(k, v) for k, v in train.items() if v != defaults[k]]
    if kind == "student" and model is not None:
        model_defaults = dataclasses.asdict(StudentConfig())
        flags += [_flag(k, v, "model-") for k, v in model.items() if v != model_defaults[k]]
    return " ".join([f"python -m cabra_models train-{kind} --out runs/{kind}"] + flags)


def _schedule(kind: str, train: dict) -> dict:

    cls = {"teacher": TeacherTrainConfig, "student": StudentTrainConfig}[kind]
    return dataclasses.asdict(cls.from_stored(train))


def _derived_limitations(kind: str, info: dict) -> list[str]:
    """What the folder's own numbers say about where the model falls short of the paper's."""
    ev = info["evaluation"]
    if kind == "teacher":
        worst = max(ev, key=lambda t: ev[t]["whole"])
        return [f"The worst task is {worst} at {ev[worst]['whole']:.4f} m (whole trial); Lazzari et al.'s "
                f"teacher ends near 0.01-0.04 m per task after 75,000 iterations."]
    rets = {v["ret_code"] for v in ev["tasks"].values()}
    out = [f"Trained {info.get('iteration', '?')} iterations; the paper's student trained 30,000."]
    out.append(f"The tasks use {len(rets)} distinct retraction code(s); the paper's student shares two across "
               f"its five tasks.")
    return out


def lr_phases(train_rows: list[dict]) -> str:
    """The learning rate over a run, read from its logged training rows, as one phrase.

    A run trained in phases (resumed with a new schedule) stores only its last phase's schedule;
    the rows' logged learning rates say what every phase did.

    >>> rows = [{"iteration": i, "lr": 1e-3} for i in (50, 100)] + [{"iteration": 150, "lr": 5e-4},
    ...         {"iteration": 200, "lr": 1e-4}, {"iteration": 250, "lr": 1e-4}]
    >>> lr_phases(rows)
    'constant 0.001 to iteration 100, falling to 0.0001 at 200, constant 0.0001 to 250'
    """
    rows = [(r["iteration"], r["lr"]) for r in train_rows if "lr" in r]
    if len(rows) < 2:
        return f"{rows[0][1]:.2g} at iteration {rows[0][0]}" if rows else ""
    flat = [math.isclose(lr, prev, rel_tol=1e-9) for (_, prev), (_, lr) in zip(rows, rows[1:])]
    ends = [i for i in range(1, len(rows)) if i == len(rows) - 1 or flat[i] != flat[i - 1]]
    parts, start_lr = [], rows[0][1]
    for end in ends:
        it, lr = rows[end]
        where = f"iteration {it}" if not parts else str(it)
        if flat[end - 1]:
            parts.append(f"constant {lr:.2g} to {where}")
        else:
            parts.append(f"{'falling' if lr < start_lr else 'rising'} to {lr:.2g} at {where}")
        start_lr = lr
    return ", ".join(parts)


def recipe_of(model: dict) -> str | None:
    """The name of the recipe in :mod:`cabra_models.training.recipes` whose model config is ``model``, or None.

    >>> from cabra_models.training.recipes import recipe
    >>> recipe_of(recipe("no-diayn")["model"])
    'no-diayn'
    """

    return next((name for name in recipe_names() if recipe(name)["model"] == model), None)


def _recipe_section(model: dict) -> list[str]:
    """The student's recipe by name, its one-command schedule, and where it departs from the paper."""

    name = recipe_of(model)
    if name is None:
        return ["This model's config is none of the recipes of `cabra_models.training.recipes`.", ""]
    r = recipe(name)
    lines = [f"Recipe `{name}` of `cabra_models.training.recipes`; its whole schedule as one command (add `--seed N`):", "",
             "```bash", training_command("student", r["train"], r["model"]), "```", ""]
    paper = dataclasses.asdict(StudentConfig(normalize_inputs=False))
    changed = [k for k, v in model.items() if v != paper[k]]
    if changed:
        lines += ["Where it departs from the paper's student (the paper's values are `StudentConfig`'s defaults, "
                  "but for `normalize_inputs`), and why:", "", "| field | ours | the paper's | why |", "|---|---|---|---|"]
        for k in changed:
            why = DEPARTURES[k][2] if k in DEPARTURES and DEPARTURES[k][0] == model[k] else \
                f"the `{name}` recipe's change (`cabra_models.training.recipes.ABLATIONS`)"
            lines.append(f"| `{k}` | {model[k]} | {paper[k]} | {why} |")
        if name == "headline":
            ours, theirs, why = DEPARTURES["schedule"]
            lines.append(f"| schedule | {ours} | {theirs} | {why} |")
        lines.append("")
    return lines


def _shown_name(folder: Path) -> str:
    """``data/...`` for a folder under a ``data`` directory, else the folder's name."""
    parts = folder.resolve().parts
    return "/".join(parts[len(parts) - 1 - parts[::-1].index("data"):]) if "data" in parts else folder.name


def _evaluation_table(kind: str, ev: dict) -> list[str]:
    if kind == "teacher":
        rows = ["| task | whole trial (m) | movement + hold (m) |", "|---|---|---|"]
        rows += [f"| {t} | {v['whole']:.4f} | {v['movement_hold']:.4f} |" for t, v in ev.items()]
        whole = [v["whole"] for v in ev.values()]
        rows.append(f"| **mean** | **{sum(whole) / len(whole):.4f}** | |")
        return ["Held-out hand L1 (10 test speeds x 32 directions, random delay, no noise), recomputed from "
                "these weights when they shipped (`python -m cabra_models eval-teacher`):", ""] + rows
    rows = ["| task | hand L1 (m) | extension code (agreement) | retraction code (agreement) |", "|---|---|---|---|"]
    rows += [f"| {t} | {v['hand_l1']:.4f} | {v['ext_code']} ({v['ext_agreement']:.2f}) | "
             f"{v['ret_code']} ({v['ret_agreement']:.2f}) |" for t, v in ev["tasks"].items()]
    rows.append(f"| **mean** | **{ev['mean']:.4f}** | {ev['distinct_ext_codes']} distinct | |")
    return ["Held-out hand L1 to the teacher (32 test directions x 3 delays, natural argmax codes and boundary), "
            "recomputed from these weights when they shipped (`python -m cabra_models eval-student`):", ""] + rows


def model_card(folder: str | Path) -> str:
    """The model card of a shipped model folder, as Markdown."""
    folder = Path(folder)
    info = json.loads((folder / "config.json").read_text())
    manifest = json.loads((folder / "manifest.json").read_text())
    kind, model, train = info["kind"], info["config"], info.get("train_config", {})
    name = _shown_name(folder)
    history = json.loads((folder / "history.json").read_text()) if (folder / "history.json").is_file() else {}
    lines = [f"# Model card: {kind} (`{name}`)", "", "## What it is", "", _WHAT[kind], ""]
    size = ", ".join(f"{k} {v}" for k, v in model.items() if k in ("n_hidden", "n_codes", "use_adapters",
                                                                   "residual_form", "phase_split"))
    loader = (f"load_ablation({folder.name!r})" if folder.parent.name == "ablations"
              else f"load_student_seed({int(train['seed'])})" if name.startswith("data/student/seeds/")
              else f"load_{kind}({'' if name == f'data/{kind}' else repr(name)})")
    lines += [f"Architecture: {size}. Loaded with `cabra_models.persistence.zoo.{loader}`, which verifies the "
              "checksums below.", ""]
    lines += ["## Intended use", "", _USE, ""]
    lines += ["## Recipe", "", f"Trained for {info.get('iteration', '?')} iterations. The schedule stored with the "
              "weights (its last phase, for a run trained in phases) as a command:", "", "```bash",
              training_command(kind, train, model if kind == "student" else None), "```", ""]
    if train:
        lines += ["Schedule: " + ", ".join(f"`{k}={v}`" for k, v in _schedule(kind, train).items()) + ".", ""]
        if info.get("iteration") is not None and info["iteration"] < train.get("iterations", 0):
            lines += [f"The run was stopped at iteration {info['iteration']} of the {train['iterations']} this "
                      "schedule names.", ""]
    phases = lr_phases(history.get("train", []))
    if phases:
        lines += [f"Learning rate over the whole run, from the logged training rows (`history.json`): {phases}.", ""]
    if kind == "student":
        lines += _recipe_section(model)
    lines += ["Model config: " + ", ".join(f"`{k}={v}`" for k, v in model.items()) + ".", ""]
    lines += ["## Data", ""]
    if kind == "teacher":
        lines += ["Trials drawn afresh each iteration from the ten tasks of `cabra_models.plant.tasks` (16 training "
                  "directions, random speed and delay, the network's training noise), seeded by iteration.", ""]
    else:
        lines += [f"Demonstrations recorded once from the shipped teacher: the five compound tasks, the 16 training "
                  f"directions x delays 25, 50, 75, {train.get('demo_repeats', 1)} repeat(s), teacher noise "
                  f"{'on' if train.get('demo_noise') else 'off'}, seed {train.get('demo_seed', 0)}; held-out: the "
                  f"32 test directions, noise off, seed {train.get('demo_seed', 0) + 1}.", ""]
    lines += ["## Evaluation", ""] + _evaluation_table(kind, info["evaluation"]) + [""]
    evals = history.get("eval", [])
    if evals:
        lines += [f"The history (`history.json`) holds {len(evals)} held-out evaluations over training "
                  f"(iterations {evals[0]['iteration']} to {evals[-1]['iteration']}) and "
                  f"{len(history.get('train', []))} training-loss rows.", ""]
    lines += ["## Known limitations", ""]
    f16 = info.get("float16")
    if f16:
        lines.append(f"- Weights {'in float16' if f16['shipped'] else 'in float32'}: float16 moved the held-out "
                     f"hand L1 by at most {f16['largest_shift_m']:.1e} m (tolerance {f16['tolerance_m']:.0e} m).")
    lines.append("- Evaluations are float32 closed loops; on another CPU they differ in the last digits "
                 "(up to a few 1e-7 m seen).")
    lines += [f"- {note}" for note in _derived_limitations(kind, info) + info.get("limitations", [])]
    lines += ["", "## Checksums", "", "SHA-256, verified on every load (`manifest.json`):", ""]
    lines += [f"- `{f}`: `{digest}`" for f, digest in manifest["files"].items()]
    return "\n".join(lines) + "\n"


def write_model_card(folder: str | Path) -> Path:
    """(Re)write ``folder/README.md`` from the folder's own files; returns its path."""
    path = Path(folder) / "README.md"
    atomic_write_bytes(path, model_card(folder).encode())
    return path
