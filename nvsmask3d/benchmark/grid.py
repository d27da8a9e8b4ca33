"""The benchmark's configurations: a grid of evaluation settings, and the paper's Table 1, 2 and 3 as presets.

``--configs`` takes tokens: ``KEY=V1,V2,...`` (an :class:`~nvsmask3d.eval.labelling.EvalConfig` field, dashes or
underscores) builds a grid, the product of every key's values; a preset name (``table1``, ``table1-3d``, ``table2``,
``table3``) adds that table's rows; ``+`` ends one grid and starts another. A configuration that several tables or
grids share is evaluated once. The rows are those of the paper (``docs/method.md#evaluation-protocol``):

- Table 1, Replica / ScanNet++: OpenMask3D† (crops of the projected 3D masks, no interpolation), NVSMask3D (3D masks,
  segmented-Gaussian interpolated views, WFB α = 0.5), and with SAM (``--sam-checkpoint`` needed) OpenMask3D and
  NVSMask3D + SAM. ``table1-3d`` keeps the rows without SAM.
- Table 2, secondary visual prompts (no SAM, WFB α = 0.5): the rows of each prompt kind's record
  (``PromptKindSpec.table2_interp``): crop without interpolation, crop, blur and segmented Gaussian with one
  interpolated view.
- Table 3, feature fusion with crop prompts (no SAM): average with N_interp 0..3, WFB α = 1 and α = 0.5 with
  N_interp 1..3.
"""

from __future__ import annotations

import itertools
import typing
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any, Dict, List, Sequence, Tuple

from nvsmask3d.console import UserInputError
from nvsmask3d.nvs.prompts import PROMPT_KINDS
from nvsmask3d.settings.eval_options import EvalConfig
from nvsmask3d.settings.identity import digest
from nvsmask3d.settings.protocols import filled


@dataclass(frozen=True)
class TableRow:
    """One configuration's row in one table."""

    table: str
    """Table key (a preset name, or ``grid`` for the user's grids)."""
    cells: Tuple[Tuple[str, str], ...]
    """(column, text) of the descriptive columns, left of AP / AP50 / AP25."""


@dataclass
class GridConfig:
    """One evaluation configuration of the benchmark."""

    id: str
    """Folder name under ``scenes/<scene>/`` (derived from the overrides; the same settings give the same id)."""
    overrides: Dict[str, Any]
    """EvalConfig fields this configuration sets (the rest come from the command's evaluation options)."""
    rows: List[TableRow] = field(default_factory=list)
    """Where the configuration appears in the tables."""

    def settings(self, base: EvalConfig) -> EvalConfig:
        """The full evaluation settings: ``base`` with this configuration's overrides."""
        return replace(base, **self.overrides)


@dataclass(frozen=True)
class TableSpec:
    """A table of the report: its title and descriptive columns."""

    title: str
    """Caption written above the table."""
    columns: Tuple[str, ...]
    """Descriptive columns (left of the AP columns)."""


_MARK = {True: "✓", False: "✗"}

TABLES: Dict[str, TableSpec] = {
    "table1": TableSpec("Table 1: open-vocabulary 3D instance segmentation",
                        ("Method", "3D Mask", "2D Mask", "Camera Interpolation")),
    "table2": TableSpec("Table 2: secondary visual prompts (no SAM, WFB α = 0.5)", ("Visual prompt", "Interp")),
    "table3": TableSpec("Table 3: feature fusion (crop prompts, no SAM)", ("Feature Fusion", "N Interpolation")),
}


def _t1(method: str, sam: bool, interp: bool, **overrides) -> Tuple[Dict[str, Any], TableRow]:
    cells = (("Method", method), ("3D Mask", "Mask3D"), ("2D Mask", "SAM" if sam else _MARK[False]),
             ("Camera Interpolation", _MARK[interp]))
    return {**overrides, "sam": sam}, TableRow("table1", cells)


def _table1(with_sam: bool) -> List[Tuple[Dict[str, Any], TableRow]]:
    rows = [
        _t1("OpenMask3D†", False, False, prompt="crop", n_interp=0, fusion="wfb", alpha=0.5),
        _t1("NVSMask3D", False, True, prompt="segmented-gaussian", n_interp=1, fusion="wfb", alpha=0.5),
    ]
    if with_sam:
        rows += [
            _t1("OpenMask3D", True, False, prompt="crop", n_interp=0, fusion="wfb", alpha=0.5),
            _t1("NVSMask3D + SAM", True, True, prompt="segmented-gaussian", n_interp=1, fusion="wfb", alpha=0.5),
        ]
    return rows


def _table2() -> List[Tuple[Dict[str, Any], TableRow]]:
    out = []  # every prompt kind's rows (its table2_interp), under its paper name, in the table's order
    for kind in PROMPT_KINDS.values():
        for n in kind.table2_interp:
            cells = (("Visual prompt", kind.title), ("Interp", _MARK[n > 0]))
            out.append(({"prompt": kind.key, "n_interp": n, "fusion": "wfb", "alpha": 0.5, "sam": False},
                        TableRow("table2", cells)))
    return out


def _table3() -> List[Tuple[Dict[str, Any], TableRow]]:
    out = []
    combos = [("average", 1.0, n) for n in range(4)] + [("wfb", a, n) for a in (1.0, 0.5) for n in (1, 2, 3)]
    for fusion, alpha, n in combos:
        name = "average" if fusion == "average" else f"WFB (α = {alpha:g})"
        cells = (("Feature Fusion", name), ("N Interpolation", str(n) if n else _MARK[False]))
        out.append(({"prompt": "crop", "n_interp": n, "fusion": fusion, "alpha": alpha, "sam": False},
                    TableRow("table3", cells)))
    return out


PRESETS = {
    "table1": lambda: _table1(with_sam=True),
    "table1-3d": lambda: _table1(with_sam=False),
    "table2": _table2,
    "table3": _table3,
}
"""Preset name -> its rows (overrides, table row)."""

GRID_FIELDS = tuple(
    f.name for f in fields(EvalConfig) if f.name not in ("use_cache", "batched", "sam_checkpoint", "sam_model_type")
)
"""EvalConfig fields a grid may vary (the rest are global evaluation options)."""


# ------------------------------------------------------------------------------------------------------------------
# Parsing
# ------------------------------------------------------------------------------------------------------------------


def _field_types() -> Dict[str, Any]:
    return typing.get_type_hints(EvalConfig)


def parse_value(key: str, text: str, annotation: Any) -> Any:
    """``text`` as a value of the EvalConfig field ``key`` of type ``annotation`` (a one-line error otherwise)."""
    origin, args = typing.get_origin(annotation), typing.get_args(annotation)
    if origin is typing.Union:
        if text in ("None", "none", "default") and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        return parse_value(key, text, inner[0])
    if origin is typing.Literal:
        if text not in args:
            raise UserInputError(f"--configs {key}={text}: {key} is one of {', '.join(map(str, args))}")
        return text
    if annotation is bool:
        if text.lower() in ("true", "yes", "1", "on"):
            return True
        if text.lower() in ("false", "no", "0", "off"):
            return False
        raise UserInputError(f"--configs {key}={text}: {key} is true or false")
    if annotation in (int, float):
        try:
            return annotation(text)
        except ValueError:
            raise UserInputError(f"--configs {key}={text}: {key} is a number ({annotation.__name__})") from None
    if annotation is Path:
        return Path(text)
    return text


def _value_slug(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:g}"
    return "".join(ch if ch.isalnum() or ch in "-." else "-" for ch in str(value))


_ID_FIRST = ("prompt", "n_interp", "fusion", "alpha")


def config_id(overrides: Dict[str, Any]) -> str:
    """A readable, deterministic folder name of a configuration's overrides (``default`` when it has none)."""
    parts = []
    order = ("prompt", "n_interp", "fusion", "alpha") + tuple(k for k in GRID_FIELDS if k not in _ID_FIRST)
    for key in order:
        if key not in overrides:
            continue
        v = overrides[key]
        if key == "prompt":
            parts.append(str(v))
        elif key == "n_interp":
            parts.append(f"n{v}")
        elif key == "fusion":
            parts.append(str(v))
        elif key == "alpha":
            parts.append(f"a{_value_slug(v)}")
        elif key in ("sam", "multi_level"):
            parts.append(key.replace("_", "-") if v else f"no-{key.replace('_', '-')}")
        else:
            parts.append(f"{key.replace('_', '-')}-{_value_slug(v)}")
    return "_".join(parts) or "default"


def _grid(pairs: List[Tuple[str, List[Any]]]) -> List[Tuple[Dict[str, Any], TableRow]]:
    keys = [k for k, _ in pairs]
    out = []
    for combo in itertools.product(*(vals for _, vals in pairs)):
        overrides = dict(zip(keys, combo))
        cells = tuple((k, _value_slug(overrides[k]) if not isinstance(overrides[k], bool) else _MARK[overrides[k]])
                      for k in keys)
        out.append((overrides, TableRow("grid", cells)))
    return out


def parse_configs(tokens: Sequence[str]) -> List[GridConfig]:
    """The benchmark's configurations from ``--configs`` tokens (see the module docstring), in order, deduplicated.

    No tokens: one configuration, the evaluation options as given (id ``default``).
    """
    types = _field_types()
    rows: List[Tuple[Dict[str, Any], TableRow]] = []
    pending: List[Tuple[str, List[Any]]] = []

    def flush() -> None:
        if pending:
            rows.extend(_grid(list(pending)))
            pending.clear()

    for token in tokens:
        for part in token.split():
            if part in ("+", ";"):
                flush()
            elif part in PRESETS:
                flush()
                rows.extend(PRESETS[part]())
            elif "=" in part:
                key, _, values = part.partition("=")
                key = key.strip().lstrip("-").replace("-", "_")
                if key not in GRID_FIELDS:
                    raise UserInputError(
                        f"--configs {part}: unknown setting {key!r}; a grid varies one of {', '.join(GRID_FIELDS)}"
                    )
                if any(k == key for k, _ in pending):
                    raise UserInputError(f"--configs: {key} given twice in one grid (separate grids with +)")
                vals = [parse_value(key, v.strip(), types[key]) for v in values.split(",") if v.strip()]
                if not vals:
                    raise UserInputError(f"--configs {part}: no values after '='")
                pending.append((key, vals))
            else:
                raise UserInputError(
                    f"--configs {part}: expected KEY=V1,V2 or a preset ({', '.join(PRESETS)}), or + between grids"
                )
    flush()
    if not rows:
        rows = [({}, TableRow("grid", ()))]
    configs: Dict[str, GridConfig] = {}
    for overrides, row in rows:
        cid = config_id(overrides)
        if cid not in configs:
            configs[cid] = GridConfig(cid, dict(overrides))
        if row not in configs[cid].rows:
            configs[cid].rows.append(row)
    return list(configs.values())


def table_spec(name: str, configs: Sequence[GridConfig]) -> TableSpec:
    """The spec of a table key (``grid``: the varied settings of the user's grids as columns)."""
    if name in TABLES:
        return TABLES[name]
    columns: List[str] = []
    for c in configs:
        for row in c.rows:
            if row.table == name:
                columns += [col for col, _ in row.cells if col not in columns]
    return TableSpec("Configurations", tuple(columns) or ("configuration",))


def table_names(configs: Sequence[GridConfig]) -> List[str]:
    """Table keys in first-appearance order (``table1-3d`` rows live in ``table1``)."""
    names: List[str] = []
    for c in configs:
        for row in c.rows:
            if row.table not in names:
                names.append(row.table)
    return names


REPORT_ONLY_FIELDS = frozenset({"headline"})
"""Evaluation options that change how results are reported, never a prediction: left out of :func:`settings_hash`,
so changing them re-evaluates nothing (the tables resolve them anew)."""


def settings_hash(settings: EvalConfig, extra: Dict[str, Any]) -> str:
    """Digest of a configuration's full evaluation settings (but :data:`REPORT_ONLY_FIELDS`) and whatever else
    decides its results (``extra``)."""
    fields = {k: v for k, v in asdict(settings).items() if k not in REPORT_ONLY_FIELDS}
    return digest({"settings": fields, **extra})


def requires_sam(configs: Sequence[GridConfig], base: EvalConfig) -> List[str]:
    """Ids of the configurations that run SAM."""
    return [c.id for c in configs if filled(c.settings(base)).sam]


def validate_configs(configs: Sequence[GridConfig], base: EvalConfig) -> None:
    """Every configuration's settings are valid; SAM rows have a checkpoint (a one-line error otherwise)."""
    sam = requires_sam(configs, base)
    if sam and base.sam_checkpoint is None:  # before each row's own check, which would name only the first
        raise UserInputError(
            f"configuration(s) {', '.join(sam)} run SAM: pass --sam-checkpoint FILE (or use --configs table1-3d for "
            "Table 1 without its SAM rows)"
        )
    for c in configs:
        try:
            c.settings(base).validate()
        except UserInputError as err:
            raise UserInputError(f"configuration {c.id}: {err}") from None


def describe(configs: Sequence[GridConfig]) -> str:
    """One line per configuration: id and overrides."""
    return "\n".join(f"{c.id}: " + (" ".join(f"{k}={v}" for k, v in c.overrides.items()) or "(defaults)")
                     for c in configs)

