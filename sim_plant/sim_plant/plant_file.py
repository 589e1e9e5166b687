"""A user's own plant: discrete state-space matrices per operating condition, in a YAML file.

The file gives the truth the simulator runs (``plant_node`` parameter ``plant_file``, the
offline ``simulate_closed_loop(..., stage=load_plant_file(path))``)::

    name: my_stage                 # for messages
    description: free text         # optional
    sample_time: 0.001             # [s], whole nanoseconds, 25 us to 100 ms
    axes: [x]                      # n = len(axes) inputs (forces) and outputs (positions)
    conditions:                    # "nominal" required; all with the same number of states
      nominal:
        A: [[1.0, 0.001], [0.0, 1.0]]   # nx x nx
        B: [[0.0], [0.001]]             # nx x n
        C: [[1.0, 0.0]]                 # n x nx
        D: [[0.0]]                      # n x n, optional, must be zero
      far: {A: ..., B: ..., C: ...}
    noise:                         # optional: the plant's own noise levels
      measurement_std: 2.0e-09     # [m] on every y channel
      disturbance_std: 0.02        # [N] added to every force

The matrices are the discrete model ``x[k+1] = A x[k] + B u[k]``, ``y[k] = C x[k]`` at
``dt = sample_time`` (ZOH-discretised, any computational delay included as states). All
conditions share the state coordinates: the state is kept when the schedule switches.
When no state is both driven by ``B`` and read by ``C`` (a one-sample input delay realised
as delay states) the rig runs its lockstep pipeline of depth two
(:attr:`sim_plant.model.PlantSimulator.input_delayed`).

Limits: :data:`MAX_PLANT_FILE_BYTES`, :data:`~sim_plant.model.MAX_PLANT_STATES` states,
:data:`~sim_plant.model.MAX_AXES` axes, :data:`~sim_plant.model.MAX_CONDITIONS`
conditions. Every problem is a :class:`PlantFileError` naming the file, the condition and
the key.

Export a built-in plant (the default wafer stage, a zoo variant, an example plant)::

    python -m sim_plant.plant_file export wafer_stage wafer_stage.yaml
    python -m sim_plant.plant_file export siso_1khz examples/plants/siso_1khz.yaml
    python -m sim_plant.plant_file check my_stage.yaml

``examples/plants/*.yaml`` are written this way from :data:`sim_plant.zoo.EXAMPLE_PLANTS`.

A ``.npz`` archive holds the same content as arrays (smaller and faster for large plants):
``name``, ``sample_time``, ``axes`` (strings), optional ``description``,
``noise/measurement_std`` and ``noise/disturbance_std``, and ``<condition>/A`` (``B``,
``C``, optional ``D``) per condition in the archive's order; :func:`write_plant_file`
writes it for a path ending in ``.npz``. It is checked exactly as the YAML file.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import tempfile
import zipfile
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import yaml

from rcrid_nodes import schema
from rcrid_nodes.config_io import clip, load_yaml_file, short_repr
from sim_plant.model import (
    WAFER_STAGE,
    NoiseConfig,
    PlantError,
    PlantSimulator,
    Stage,
    StateSpaceCondition,
    StateSpaceStage,
    true_plant,
)

#: Largest plant file [bytes]: four conditions of a 200-state plant written by
#: :func:`write_plant_file` (about 0.9 MB each).
MAX_PLANT_FILE_BYTES: int = 4_000_000

_TOP_KEYS = {"name", "description", "sample_time", "axes", "conditions", "noise"}
_REQUIRED = ("name", "sample_time", "axes", "conditions")
_MATRIX_KEYS = ("A", "B", "C", "D")
_NOISE_KEYS = ("measurement_std", "disturbance_std")


class PlantFileError(PlantError):
    """A plant file cannot be read, or its content is not a valid plant."""


def _matrix(value: object, where: str) -> np.ndarray:
    """A list of rows of numbers as a float array (rows of equal length, finite)."""
    return schema.matrix(value, where, PlantFileError)


def plant_from_dict(doc: object, source: str = "plant") -> StateSpaceStage:
    """Build the plant of a parsed plant file.

    Parameters
    ----------
    doc : object
        The parsed document (module docstring for the layout).
    source : str
        How messages name the input (``"plant file my.yaml"``).

    Returns
    -------
    StateSpaceStage
        The plant.

    Raises
    ------
    PlantFileError
        Naming ``source``, the condition and the key of the first problem.

    """
    if not isinstance(doc, dict):
        raise PlantFileError(f"{source}: must be a mapping with keys {list(_REQUIRED)}, got "
                             f"{type(doc).__name__}")
    unknown = sorted(str(k) for k in set(doc) - _TOP_KEYS)
    if unknown:
        raise PlantFileError(f"{source}: unknown keys {unknown} (known: {sorted(_TOP_KEYS)})")
    for key in _REQUIRED:
        if key not in doc:
            raise PlantFileError(f"{source}: missing key {key!r}")
    name, description = doc["name"], doc.get("description", "")
    if not isinstance(name, str) or not name.strip():
        raise PlantFileError(f"{source}: name must be a non-empty string, got {short_repr(name)}")
    if not isinstance(description, str):
        raise PlantFileError(f"{source}: description must be a string, got {short_repr(description)}")
    if not schema.is_number(doc["sample_time"]):
        raise PlantFileError(f"{source}: sample_time must be a number [s], got "
                             f"{short_repr(doc['sample_time'])}")
    axes = doc["axes"]
    if not isinstance(axes, list) or not all(isinstance(a, str) for a in axes):
        raise PlantFileError(f"{source}: axes must be a list of names, got {short_repr(axes)}")
    table = doc["conditions"]
    if not isinstance(table, dict) or "nominal" not in table:
        raise PlantFileError(f"{source}: conditions must be a mapping of condition name to "
                             f"matrices with 'nominal' among them, got {short_repr(table)}")
    n = len(axes)
    conditions = []
    for cname in ["nominal", *(c for c in table if c != "nominal")]:
        where = f"{source}: condition {cname!r}"
        if not isinstance(cname, str):
            raise PlantFileError(f"{where}: the name must be a string")
        entry = table[cname]
        if not isinstance(entry, dict):
            raise PlantFileError(f"{where}: must be a mapping with keys A, B, C (and D), got "
                                 f"{short_repr(entry)}")
        extra = sorted(str(k) for k in set(entry) - set(_MATRIX_KEYS))
        if extra:
            raise PlantFileError(f"{where}: unknown keys {extra} (known: A, B, C, D)")
        mats = {}
        for key in _MATRIX_KEYS:
            if key in entry:
                mats[key] = _matrix(entry[key], f"{where}: {key}")
            elif key == "D":
                mats[key] = np.zeros((n, n))
            else:
                raise PlantFileError(f"{where}: missing key {key!r}")
        conditions.append(StateSpaceCondition(cname, **mats))
    noise = None
    if doc.get("noise") is not None:
        levels = doc["noise"]
        if not isinstance(levels, dict) or set(levels) - set(_NOISE_KEYS):
            raise PlantFileError(f"{source}: noise must be a mapping with keys {list(_NOISE_KEYS)}, "
                                 f"got {short_repr(levels)}")
        for key in _NOISE_KEYS:
            if key in levels and not schema.is_number(levels[key]):
                raise PlantFileError(f"{source}: noise: {key} must be a number, got "
                                     f"{short_repr(levels[key])}")
        try:
            noise = NoiseConfig(**{k: float(v) for k, v in levels.items()})
        except PlantError as exc:
            raise PlantFileError(f"{source}: noise: {exc}") from None
    try:
        return StateSpaceStage(name=name, axes=tuple(axes), sample_time=float(doc["sample_time"]),
                               conditions=tuple(conditions), noise=noise, description=description)
    except PlantFileError:
        raise
    except PlantError as exc:
        raise PlantFileError(f"{source}: {exc}") from None


def _scalar(v: np.ndarray) -> object:
    return v.item() if v.ndim == 0 else v.tolist()


def _read_npz(path: Path) -> dict:
    """The document of a ``.npz`` plant file (module docstring), uncompressed size checked first."""
    what = f"plant file {path}"
    try:
        with zipfile.ZipFile(path) as zf:
            size = sum(info.file_size for info in zf.infolist())
        if size > MAX_PLANT_FILE_BYTES:
            raise PlantFileError(f"{what}: holds {size} bytes uncompressed, more than the limit of "
                                 f"{MAX_PLANT_FILE_BYTES} bytes (MAX_PLANT_FILE_BYTES)")
        with np.load(path, allow_pickle=False) as f:
            arrays = {k: f[k] for k in f.files}
    except PlantFileError:
        raise
    except (zipfile.BadZipFile, ValueError, OSError, EOFError, KeyError) as exc:
        raise PlantFileError(f"{what}: not a valid .npz archive ({type(exc).__name__}: "
                             f"{clip(str(exc))})") from None
    doc: dict = {}
    for key, v in arrays.items():
        head, _, tail = key.partition("/")
        if not tail:
            doc[key] = _scalar(v)
        elif head == "noise":
            doc.setdefault("noise", {})[tail] = _scalar(v)
        else:
            doc.setdefault("conditions", {}).setdefault(head, {})[tail] = _scalar(v)
    return doc


def load_plant_file(path: str | Path) -> StateSpaceStage:
    """Read a plant file (YAML or ``.npz``, module docstring) as a :class:`~sim_plant.model.StateSpaceStage`.

    Parameters
    ----------
    path : str or pathlib.Path
        The file, at most :data:`MAX_PLANT_FILE_BYTES` (a ``.npz``: uncompressed).

    Returns
    -------
    StateSpaceStage
        Usable as ``stage=`` of :class:`~sim_plant.model.PlantSimulator`,
        :func:`~sim_plant.model.simulate_closed_loop`, :func:`~sim_plant.model.true_plant`
        and :func:`~sim_plant.model.true_plant_frf`.

    Raises
    ------
    PlantFileError
        The file cannot be read, is too large, is not valid YAML or not a valid plant
        (the message names the file, the condition and the key).

    """
    path = Path(path)
    if path.suffix.lower() == ".npz":
        if not path.is_file():
            raise PlantFileError(f"plant file {path}: cannot be read (no such file)")
        doc = _read_npz(path)
    else:
        doc = load_yaml_file(path, PlantFileError, "plant file", MAX_PLANT_FILE_BYTES,
                             "MAX_PLANT_FILE_BYTES")
    return plant_from_dict(doc, f"plant file {path}")


def _rows(m: np.ndarray) -> list[list[float]]:
    return [[float(v) for v in row] for row in np.asarray(m, dtype=float)]


def plant_to_dict(stage: Stage, *, noise: NoiseConfig | None = None,
                  description: str | None = None) -> dict:
    """The plant file content of any stage: its :func:`~sim_plant.model.true_plant` matrices.

    Parameters
    ----------
    stage : ModalStage or StateSpaceStage
        The plant; every condition is written, ``"nominal"`` first.
    noise : NoiseConfig or None
        Noise levels to write; ``None``: the stage's own (a :class:`StateSpaceStage`'s
        ``noise``), none for a modal stage.
    description : str or None
        Text to write; ``None``: the stage's own, or a line naming the modal stage.

    Returns
    -------
    dict
        Plain data (floats as Python floats, written exactly by ``yaml.safe_dump``).

    """
    own_noise = getattr(stage, "noise", None)
    own_text = getattr(stage, "description", None)
    if own_text is None:
        own_text = (f"modal stage {stage.name!r} exported by sim_plant.plant_file: "
                    f"{len(stage.modes)} flexible modes, {stage.delay_samples} sample(s) of input "
                    f"delay, ZOH at {stage.sample_time} s")
    doc: dict = {"name": stage.name, "description": own_text if description is None else description,
                 "sample_time": float(stage.sample_time), "axes": list(stage.axes), "conditions": {}}
    for cname in stage.condition_names:
        sys_ = true_plant(cname, stage=stage)
        doc["conditions"][cname] = {key: _rows(getattr(sys_, key)) for key in _MATRIX_KEYS}
    levels = own_noise if noise is None else noise
    if levels is not None:
        doc["noise"] = {"measurement_std": float(levels.measurement_std),
                        "disturbance_std": float(levels.disturbance_std)}
    return doc


def write_plant_file(stage: Stage, path: str | Path, *, noise: NoiseConfig | None = None,
                     description: str | None = None) -> Path:
    """Write any stage as a plant file that :func:`load_plant_file` reads back exactly.

    Floats are written with ``repr`` (shortest round-trip form; a ``.npz`` holds the
    doubles themselves), so the loaded matrices equal :func:`~sim_plant.model.true_plant`
    of ``stage`` bit for bit. The file is replaced atomically.

    Parameters
    ----------
    stage : ModalStage or StateSpaceStage
        The plant.
    path : str or pathlib.Path
        Output file (its directory must exist); YAML, or ``.npz`` when it ends so.
    noise, description
        See :func:`plant_to_dict`.

    Returns
    -------
    pathlib.Path
        The written file.

    Raises
    ------
    PlantFileError
        If the text would exceed :data:`MAX_PLANT_FILE_BYTES` or cannot be written.

    """
    path = Path(path)
    doc = plant_to_dict(stage, noise=noise, description=description)
    if path.suffix.lower() == ".npz":
        arrays = {k: np.asarray(v) for k, v in doc.items() if k not in ("conditions", "noise")}
        arrays.update({f"noise/{k}": np.asarray(v) for k, v in doc.get("noise", {}).items()})
        for cname, mats in doc["conditions"].items():
            arrays.update({f"{cname}/{k}": np.asarray(m, dtype=float) for k, m in mats.items()})
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        data = buf.getvalue()
        with zipfile.ZipFile(io.BytesIO(data)) as zf:
            size = sum(info.file_size for info in zf.infolist())
    else:
        text = yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=1_000_000)
        header = (f"# rcrid plant file (sim_plant.plant_file): {stage.name}, {len(stage.axes)} "
                  f"axes, {stage.nstates} states, Ts = {stage.sample_time} s\n")
        data = (header + text).encode("utf-8")
        size = len(data)
    if size > MAX_PLANT_FILE_BYTES:
        raise PlantFileError(f"plant file {path}: {size} bytes is larger than the limit of "
                             f"{MAX_PLANT_FILE_BYTES} bytes (MAX_PLANT_FILE_BYTES)")
    tmp = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
        with os.fdopen(fd, "wb") as fh:
            os.fchmod(fh.fileno(), 0o644)
            fh.write(data)
        os.replace(tmp, path)
    except OSError as exc:
        if tmp is not None and os.path.exists(tmp):
            os.unlink(tmp)
        raise PlantFileError(f"plant file {path}: cannot be written ({exc.strerror or exc})") from None
    return path


def builtin_plants() -> dict[str, tuple[Stage, NoiseConfig | None]]:
    """Plants ``export`` knows: the default stage, the zoo variants and the example plants."""
    from sim_plant.zoo import EXAMPLE_PLANTS, ZOO

    out: dict[str, tuple[Stage, NoiseConfig | None]] = {WAFER_STAGE.name: (WAFER_STAGE, NoiseConfig())}
    for v in ZOO:
        out.setdefault(v.name, (v.stage, v.noise))
    for name, stage in EXAMPLE_PLANTS.items():
        out[name] = (stage, stage.noise)
    return out


def describe(stage: StateSpaceStage) -> str:
    """One paragraph about a loaded plant (what ``check`` prints)."""
    sim = PlantSimulator([(i, c) for i, c in enumerate(stage.condition_names)], stage=stage)
    poles = max(float(np.max(np.abs(np.linalg.eigvals(c.A)))) for c in stage.conditions)
    return (f"{stage.name}: {stage.n_axes} axes {list(stage.axes)}, {stage.nstates} states, "
            f"Ts = {stage.sample_time} s, conditions {list(stage.condition_names)}, "
            f"largest |pole| {poles:.6g}, one-sample input delay (rig pipeline): "
            f"{'yes' if sim.input_delayed else 'no'}"
            + (f", noise {stage.noise.measurement_std:g} m / {stage.noise.disturbance_std:g} N"
               if stage.noise else ""))


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m sim_plant.plant_file {export NAME OUT | check FILE}``; 0 ok, 2 on an error."""
    parser = argparse.ArgumentParser(prog="python -m sim_plant.plant_file",
                                     description="Export a built-in plant to a plant file, or "
                                                 "check a plant file.")
    sub = parser.add_subparsers(dest="command", required=True)
    exp = sub.add_parser("export", help="write a built-in plant (wafer_stage, a zoo variant, "
                                        "siso_1khz, three_axis_10khz) as a plant file")
    exp.add_argument("name")
    exp.add_argument("out", type=Path)
    chk = sub.add_parser("check", help="load a plant file and print what it holds")
    chk.add_argument("file", type=Path)
    args = parser.parse_args(argv)
    try:
        if args.command == "export":
            plants = builtin_plants()
            if args.name not in plants:
                raise PlantFileError(f"export: unknown plant {args.name!r}; known: {sorted(plants)}")
            stage, noise = plants[args.name]
            write_plant_file(stage, args.out, noise=noise)
            print(describe(load_plant_file(args.out)))
        else:
            print(describe(load_plant_file(args.file)))
    except PlantError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
