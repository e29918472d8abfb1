"""Scores of the tool's outputs against a synthetic scene's truth CSV (tests, benchmarks)."""

from __future__ import annotations

import numpy as np
import pandas as pd

from dirtcone.timelapse.stabilize import MATRIX_COLUMNS, apply_matrix

__all__ = ["MATRIX_COLUMNS", "flag_scores", "read_csv", "stabilization_errors", "static_grid",
           "track_errors"]


def read_csv(path) -> pd.DataFrame:
    return pd.read_csv(path, comment="#")


def static_grid(width: int, height: int, top_fraction: float = 0.44) -> np.ndarray:
    """Points spread over the static band of a synthetic scene [px]."""
    return np.array([(x, y) for x in np.linspace(0.05 * width, 0.95 * width, 10)
                     for y in np.linspace(0.03 * height, top_fraction * height, 5)])


def stabilization_errors(truth: pd.DataFrame, stab: pd.DataFrame, grid: np.ndarray) -> dict:
    """RMS distance [px] between estimated and true frame-to-reference maps over
    ``grid``, per frame that the tool accepted."""
    truth = truth.drop_duplicates("frame").set_index("frame")
    out = {}
    for _, row in stab[stab["flag"] == "ok"].iterrows():
        m = row[list(MATRIX_COLUMNS)].to_numpy(float).reshape(3, 3)
        mt = truth.loc[row["frame"], list(MATRIX_COLUMNS)].to_numpy(float).reshape(3, 3)
        d = apply_matrix(m, grid) - apply_matrix(mt, grid)
        out[row["frame"]] = float(np.sqrt((d**2).sum(axis=1).mean()))
    return out


def flag_scores(truth: pd.DataFrame, stab: pd.DataFrame) -> tuple[float, float]:
    """Precision and recall of the frame flags against the expected ones."""
    expected = truth.drop_duplicates("frame").set_index("frame")["expected_flag"] != "ok"
    got = stab.set_index("frame")["flag"] != "ok"
    got = got.reindex(expected.index, fill_value=False)
    tp = float((expected & got).sum())
    precision = tp / max(1.0, float(got.sum()))
    recall = tp / max(1.0, float(expected.sum()))
    return precision, recall


def track_errors(truth: pd.DataFrame, tracks: pd.DataFrame) -> dict:
    """RMS errors of H [m] and z_ice [m] over accepted values, and their count."""
    j = tracks.merge(truth, on=["frame", "cone"], suffixes=("", "_t"))
    ok = j[j["flag"] == "ok"]
    return {"H_rms_m": float(np.sqrt(np.mean((ok["H_m"] - ok["H_m_t"]) ** 2))),
            "z_rms_m": float(np.sqrt(np.mean((ok["z_ice_m"] - ok["z_ice_m_t"]) ** 2))),
            "n_ok": len(ok),
            "n_good_frames_rows": int((j["expected_flag"] == "ok").sum()),
            "top_y_max_err_px": float(np.abs(ok["top_y_px"] - ok["top_y_px_t"]).max())}
