"""Read, add and replace per-frame columns of a LeRobot v3 dataset, atomically.

Reward annotators and the labelling tool add columns such as ``reward.progressor`` or
``episode_success`` to an existing dataset. LeRobot's ``dataset_tools.modify_features`` writes a
copy but gives new features no statistics; here a column change updates everything a LeRobot
dataset holds about a feature: the data parquet files, ``meta/info.json``, ``meta/stats.json`` and
the per-episode ``stats/<name>/*`` columns of ``meta/episodes``. Videos are never rewritten (the
staging copy hard-links them). Provenance of each column goes to ``meta/progressor_provenance.json``.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq

from progressor_lerobot.staging import staged_dataset

PROVENANCE_FILE = "meta/progressor_provenance.json"
REWARD_PREFIX = "reward."
# Columns every LeRobot frame has; they are never added, replaced or removed here.
_PROTECTED = {"index", "episode_index", "frame_index", "timestamp", "task_index"}


def _info(root: Path) -> dict:
    return json.loads((root / "meta" / "info.json").read_text())


def _data_files(root: Path) -> list[Path]:
    files = sorted((root / "data").glob("*/*.parquet"))
    if not files:
        raise FileNotFoundError(f"{root} has no data parquet files under data/: not a LeRobot v3 dataset")
    return files


def frame_table(root: str | Path) -> pd.DataFrame:
    """``index``, ``episode_index``, ``frame_index`` (and ``episode_success`` if present), by ``index``."""
    root = Path(root)
    wanted = ["index", "episode_index", "frame_index"]
    if "episode_success" in _info(root)["features"]:
        wanted.append("episode_success")
    parts = [pq.read_table(f, columns=wanted).to_pandas() for f in _data_files(root)]
    return pd.concat(parts).sort_values("index").reset_index(drop=True)


def episode_success(table: pd.DataFrame) -> dict[int, bool] | None:
    """``{episode: label}`` from a :func:`frame_table`, or None when the dataset has no ``episode_success``."""
    if "episode_success" not in table:
        return None
    first = table.groupby("episode_index")["episode_success"].first()
    return {int(e): bool(np.asarray(v).reshape(-1)[0] == 1) for e, v in first.items()}


def read_frame_columns(root: str | Path, names: Sequence[str]) -> dict[str, np.ndarray]:
    """Per-frame values of ``names``, ordered by the global frame ``index``: (N,) or (N, k)."""
    root = Path(root)
    features = _info(root)["features"]
    unknown = [n for n in names if n not in features]
    if unknown:
        raise KeyError(f"columns {unknown} not in dataset {root}; it has {sorted(features)}")
    parts = [pq.read_table(f, columns=["index", *names]).to_pandas() for f in _data_files(root)]
    df = pd.concat(parts).sort_values("index")
    return {n: np.stack(df[n].to_numpy()) if df[n].dtype == object else df[n].to_numpy() for n in names}


def reward_columns(root: str | Path) -> list[str]:
    """Names of the dataset's features that start with ``reward.``."""
    return sorted(k for k in _info(Path(root))["features"] if k.startswith(REWARD_PREFIX))


def _feature_spec(values: np.ndarray) -> dict:
    shape = (1,) if values.ndim == 1 else tuple(values.shape[1:])
    return {"dtype": str(values.dtype), "shape": list(shape), "names": None}


def _stats(values: np.ndarray) -> dict[str, np.ndarray]:
    from lerobot.datasets.compute_stats import get_feature_stats

    v = values.reshape(len(values), -1).astype(np.float64)
    return get_feature_stats(v, axis=0, keepdims=False)


def _validate(root: Path, columns: dict[str, np.ndarray], remove: Sequence[str], total_frames: int,
              features: dict) -> dict[str, np.ndarray]:
    checked = {}
    for name, values in columns.items():
        if name in _PROTECTED or features.get(name, {}).get("dtype") in ("video", "image"):
            raise ValueError(f"column {name!r} is part of LeRobot's frame layout or a camera and cannot be replaced")
        values = np.asarray(values)
        if values.dtype == np.float64:
            values = values.astype(np.float32)
        if len(values) != total_frames:
            raise ValueError(f"column {name!r} has {len(values)} values but dataset {root} has {total_frames} frames")
        if values.dtype.kind == "f" and not np.isfinite(values).all():
            raise ValueError(f"column {name!r} has {int((~np.isfinite(values)).sum())} non-finite values")
        checked[name] = values
    missing = [n for n in remove if n not in features]
    if missing:
        raise KeyError(f"cannot remove {missing}: not in dataset {root}")
    if any(n in _PROTECTED or features[n].get("dtype") in ("video", "image") for n in remove):
        raise ValueError(f"cannot remove LeRobot's frame layout columns or cameras: {list(remove)}")
    return checked


def _rewrite_data(stage: Path, columns: dict[str, np.ndarray], remove: Sequence[str], features: dict) -> None:
    """Rewrite each data file through HF ``datasets`` with the new features, as LeRobot's writer does."""
    import datasets

    from lerobot.datasets.feature_utils import get_hf_features_from_features

    # info.json stores shapes as lists; LeRobot compares them with tuples (shape (1,) -> scalar column).
    hf_features = get_hf_features_from_features({k: {**v, "shape": tuple(v["shape"])} for k, v in features.items()})
    for path in _data_files(stage):
        df = pq.read_table(path).to_pandas().drop(columns=[*remove, *columns], errors="ignore")
        index = df["index"].to_numpy()
        for name, values in columns.items():
            picked = values[index]
            df[name] = picked if picked.ndim == 1 else list(picked.reshape(len(picked), -1))
        table = datasets.Dataset.from_dict(
            {k: df[k].tolist() for k in hf_features}, features=hf_features, split="train"
        ).with_format("arrow")[:]
        tmp = path.with_suffix(".tmp")
        pq.write_table(table, tmp, compression="snappy", use_dictionary=True)
        tmp.replace(path)


def _rewrite_episode_stats(stage: Path, columns: dict[str, np.ndarray], remove: Sequence[str]) -> None:
    for path in sorted((stage / "meta" / "episodes").glob("*/*.parquet")):
        df = pq.read_table(path).to_pandas()
        gone = [c for c in df.columns if any(c.startswith(f"stats/{n}/") for n in [*remove, *columns])]
        df = df.drop(columns=gone)
        for name, values in columns.items():
            per_episode = [_stats(values[int(a):int(b)]) for a, b in zip(df["dataset_from_index"], df["dataset_to_index"])]
            for stat in per_episode[0]:
                df[f"stats/{name}/{stat}"] = [np.atleast_1d(s[stat]).tolist() for s in per_episode]
        tmp = path.with_suffix(".tmp")
        pq.write_table(pa.Table.from_pandas(df, preserve_index=False), tmp, compression="snappy")
        tmp.replace(path)


def write_frame_columns(
    root: str | Path,
    columns: dict[str, np.ndarray],
    *,
    output_root: str | Path | None = None,
    remove: Sequence[str] = (),
    provenance: dict | None = None,
    overwrite: bool = False,
) -> Path:
    """Add or replace per-frame ``columns`` (values ordered by global ``index``) and drop ``remove``.

    float64 values are stored as float32; a 1-D array becomes a feature of shape (1,). Non-finite
    float values are refused. ``provenance`` (a JSON-able dict) is recorded for every written
    column. ``output_root`` writes a modified copy there and leaves ``root`` untouched. Returns the
    folder written. Nothing changes on disk unless the whole write succeeds.
    """
    root = Path(root)
    info = _info(root)
    features = info["features"]
    columns = _validate(root, columns, remove, int(info["total_frames"]), features)
    target = Path(output_root) if output_root is not None else root
    with staged_dataset(target, copy_from=root, overwrite=overwrite) as stage:
        new_features = {k: v for k, v in features.items() if k not in remove}
        new_features.update({name: _feature_spec(values) for name, values in columns.items()})
        _rewrite_data(stage, columns, remove, new_features)
        _rewrite_episode_stats(stage, columns, remove)

        info["features"] = new_features
        (stage / "meta" / "info.json").write_text(json.dumps(info, indent=4))

        stats_path = stage / "meta" / "stats.json"
        stats = json.loads(stats_path.read_text()) if stats_path.exists() else {}
        for name in remove:
            stats.pop(name, None)
        for name, values in columns.items():
            stats[name] = {k: np.atleast_1d(v).tolist() for k, v in _stats(values).items()}
        stats_path.write_text(json.dumps(stats, indent=4))

        prov_path = stage / PROVENANCE_FILE
        record = json.loads(prov_path.read_text()) if prov_path.exists() else {}
        for name in remove:
            record.pop(name, None)
        if provenance is not None:
            for name in columns:
                record[name] = provenance
        prov_path.write_text(json.dumps(record, indent=2, sort_keys=True))
    return target


def read_provenance(root: str | Path) -> dict:
    """The provenance record of every column written by this toolkit (empty if none)."""
    path = Path(root) / PROVENANCE_FILE
    return json.loads(path.read_text()) if path.exists() else {}
