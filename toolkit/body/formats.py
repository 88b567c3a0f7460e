"""Readers for body model files: the project's npz and smplx-style npz."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from toolkit.body.model import SMPL_JOINT_NAMES, BodyModel
from toolkit.errors import UnderclothError


def read_model_file(path: Path) -> BodyModel:
    """Dispatch on the file's suffix and content; every failure names the file."""
    suffix = path.suffix.lower()
    try:
        if suffix == ".npz":
            with np.load(path, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files}
            return _from_npz(data, path)
    except UnderclothError:
        raise
    except Exception as exc:  # zip/pickle/format errors from numpy
        raise UnderclothError(f"{path}: cannot read model file ({exc})") from exc
    raise UnderclothError(f"{path}: unknown model format '{suffix}'; expected .npz or .pkl")


def _scalar_str(data: dict, key: str, default: str = "") -> str:
    if key not in data:
        return default
    v = np.asarray(data[key])
    return str(v.item() if v.ndim == 0 else v.reshape(-1)[0])


def _from_npz(data: dict, path: Path) -> BodyModel:
    required = ("v_template", "f", "shapedirs", "J_regressor", "weights")
    missing = [k for k in required if k not in data]
    if missing:
        raise UnderclothError(f"{path}: not a body model, missing arrays {missing}")
    if "parents" in data:
        parents = data["parents"]
    elif "kintree_table" in data:
        parents = np.asarray(data["kintree_table"])[0].astype(np.int64)
        parents[0] = -1
    else:
        raise UnderclothError(f"{path}: missing kinematic tree ('parents' or 'kintree_table')")
    posedirs = data.get("posedirs")
    if posedirs is not None and posedirs.ndim == 2:  # smplx stores (P, 3N)
        posedirs = posedirs.reshape(posedirs.shape[0], -1, 3).transpose(1, 2, 0)
    names = tuple(data["joint_names"]) if "joint_names" in data else SMPL_JOINT_NAMES[: len(parents)]
    return BodyModel(
        v_template=data["v_template"], f=data["f"], shapedirs=data["shapedirs"],
        J_regressor=data["J_regressor"], weights=data["weights"], parents=parents,
        posedirs=posedirs, gender=_scalar_str(data, "gender", "neutral"), joint_names=names,
        source=_scalar_str(data, "source", str(path)), licence=_scalar_str(data, "licence"),
        path=str(path),
    )
