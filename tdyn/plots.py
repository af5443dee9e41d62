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


def hydraulics(path: str | Path, time_s, outputs: dict, title: str, levels: dict | None = None) -> None:
    """Six panels of the hydrostatic drive: engine speed, displacements, line pressure (with the valve
    settings in `levels`, name -> Pa, as dashed lines), relief flow, motor torque and speed, axle torques."""
    t = np.asarray(time_s)
    o = {k: np.asarray(v) for k, v in outputs.items()}
    fig, ax = plt.subplots(3, 2, figsize=(12, 9), sharex=True)
    ax[0, 0].plot(t, o["engine_speed_rpm"])
    ax[0, 0].set_ylabel("engine speed [rpm]")
    ax[0, 1].plot(t, o["pump_displacement_m3"] * 1e6, label="pump")
    ax[0, 1].plot(t, o["motor_displacement_m3"] * 1e6, label="motor")
    ax[0, 1].set_ylabel("displacement [cm^3/rev]")
    ax[1, 0].plot(t, o["pressure_Pa"] / 1e5, label="drive line")
    for i, (name, level) in enumerate((levels or {}).items()):
        ax[1, 0].axhline(level / 1e5, ls="--", lw=0.8, color=f"C{i + 1}", label=name)
    ax[1, 0].set_ylabel("p_boost + dp [bar] (< 0: braking)")
    ax[1, 1].plot(t, o["relief_flow_m3_s"] * 6e4)
    ax[1, 1].set_ylabel("relief flow [L/min]")
    ax[2, 0].plot(t, o["motor_torque_Nm"], label="torque [N m]")
    ax[2, 0].plot(t, o["motor_speed_rad_s"], label="speed [rad/s]")
    ax[2, 0].set_ylabel("motor")
    ax[2, 1].plot(t, o["front_axle_torque_Nm"], label="front axle")
    ax[2, 1].plot(t, o["rear_axle_torque_Nm"], label="rear axle")
    ax[2, 1].set_ylabel("propeller-shaft torque [N m]")
    for a in ax[2]:
        a.set_xlabel("time [s]")
    for a in ax.flat:
        a.grid(alpha=0.3)
        if a.get_legend_handles_labels()[0]:
            a.legend(loc="best", fontsize=8)
    fig.suptitle(title)
    save(fig, path)
