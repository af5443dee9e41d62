"""Figures a test engineer looks at: axle torques, speeds, slips and loads over time; steady bars."""

from __future__ import annotations

import io
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from tdyn.files import atomic_write_bytes  # noqa: E402
from tdyn.loads import WHEELS  # noqa: E402


def save(fig, path: str | Path) -> None:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches="tight")
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def timeseries(path: str | Path, time_s, outputs: dict, title: str) -> None:
    """Four panels: front/rear axle torque, vehicle speed, wheel slips, wheel loads."""
    t = np.asarray(time_s)
    fig, ax = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    ax[0].plot(t, outputs["front_axle_torque_Nm"], label="front axle (measured channel)")
    ax[0].plot(t, outputs["rear_axle_torque_Nm"], label="rear axle")
    ax[0].plot(t, np.asarray(outputs["front_axle_torque_Nm"]) + np.asarray(outputs["rear_axle_torque_Nm"]),
               "k--", lw=0.8, label="total")
    ax[0].set_ylabel("propeller-shaft torque [N m]")
    ax[1].plot(t, outputs["vehicle_speed_mps"], label="vehicle speed v_x")
    ax[1].set_ylabel("speed [m/s]")
    for i, w in enumerate(WHEELS):
        ax[2].plot(t, np.asarray(outputs["wheel_slip"])[:, i] * 100.0, label=w)
        ax[3].plot(t, np.asarray(outputs["wheel_load_N"])[:, i] / 1e3, label=w)
    ax[2].set_ylabel("longitudinal slip [%]")
    ax[3].set_ylabel("wheel load [kN]")
    ax[3].set_xlabel("time [s]")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(loc="best", fontsize=8)
    ax[0].set_title(title)
    save(fig, path)


def steady_bars(path: str | Path, values: dict, title: str) -> None:
    """Per-wheel torque, slip and load of a steady operating point, as bars."""
    fig, ax = plt.subplots(1, 3, figsize=(12, 3.8))
    x = np.arange(4)
    panels = [("wheel_torque_Nm", 1.0, "wheel torque [N m]"), ("wheel_slip", 100.0, "longitudinal slip [%]"),
              ("wheel_load_N", 1e-3, "wheel load [kN]")]
    for a, (key, scale, label) in zip(ax, panels):
        a.bar(x, np.asarray(values[key]) * scale, color=["C0", "C0", "C1", "C1"])
        a.set_xticks(x, WHEELS)
        a.set_ylabel(label)
        a.grid(alpha=0.3, axis="y")
        a.axhline(0.0, color="k", lw=0.6)
    fig.suptitle(title)
    save(fig, path)
