"""Figures a test engineer looks at: axle torques, speeds, slips and loads over time; steady bars;
one output of a design sweep over its grid.

Figures are matplotlib.figure.Figure objects drawn through the Agg canvas (FigureCanvasAgg), so
importing this module selects no global matplotlib backend and opens no window.
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from tdyn.files import atomic_write_bytes
from tdyn.loads import WHEELS


def subplots(nrows: int = 1, ncols: int = 1, figsize=None, **kwargs):
    """(figure, axes) like matplotlib.pyplot.subplots, for a figure that `save` writes."""
    fig = Figure(figsize=figsize, layout=kwargs.pop("layout", None))
    FigureCanvasAgg(fig)
    return fig, fig.subplots(nrows, ncols, **kwargs)


def save(fig, path: str | Path) -> None:
    """Write fig as a PNG (120 dpi), atomically: cropped to its artists (bbox_inches="tight", which
    draws the figure twice) unless a layout engine (layout="constrained") has fitted it already."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=120, bbox_inches=None if fig.get_layout_engine() else "tight")
    atomic_write_bytes(path, buf.getvalue())


def timeseries(path: str | Path, time_s, outputs: dict, title: str) -> None:
    """Four panels: front/rear axle torque, vehicle speed, wheel slips, wheel loads."""
    t = np.asarray(time_s)
    fig, ax = subplots(4, 1, figsize=(9, 10), sharex=True)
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
    fig, ax = subplots(1, 3, figsize=(12, 3.8))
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
    fig, ax = subplots(3, 2, figsize=(12, 9), sharex=True)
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


def _panels(axes: list, max_panels: int) -> tuple[list, list, str]:
    """(axes beyond the first two, their value combinations, one per panel, and a note on the title
    when there are more than max_panels: the rest held at their first value)."""
    rest = axes[2:]
    combos = [()]
    for a in rest:
        combos = [c + (v,) for c in combos for v in a.values]
    if len(combos) <= max_panels:
        return rest, combos, ""
    if len(rest) > 1:
        return rest, [c for c in combos if c[1:] == combos[0][1:]][:max_panels], " (further axes held at their first value)"
    return rest, combos[:max_panels], f" (first {max_panels} values)"


def _label(name: str, v) -> str:
    return f"{name} = {v}" if isinstance(v, str) else f"{name} = {v:g}"


def _positions(values, column) -> np.ndarray:
    """Each point's position among an axis' values (-1 for a value not on the axis)."""
    where = {v: k for k, v in enumerate(values)}
    return np.asarray([where.get(v, -1) for v in np.asarray(column).tolist()], dtype=int)


def _first_values(cell, n: int, y, sel) -> np.ndarray:
    """[n]: at each cell number 0..n-1 the y of the first point of sel in that cell (NaN for none);
    cell [points], -1 off the grid. One pass over the points, where a mask per cell is quadratic."""
    pts = np.flatnonzero(sel & (cell >= 0))
    cells, first = np.unique(cell[pts], return_index=True)
    out = np.full(n, np.nan)
    out[cells] = y[pts[first]]
    return out


def _heatmap(fig, a, x_axis, second, columns, y, sel, output, scale) -> None:
    """y over the first two numeric axes of the points sel, as a colour map on one scale."""
    xs, ss = np.asarray(x_axis.values), np.asarray(second.values)
    i, j = _positions(x_axis.values, columns[x_axis.name]), _positions(second.values, columns[second.name])
    grid = _first_values(np.where((i >= 0) & (j >= 0), j * xs.size + i, -1), ss.size * xs.size, y, sel)
    im = a.pcolormesh(xs, ss, grid.reshape(ss.size, xs.size), shading="nearest", cmap="viridis",
                      vmin=scale[0], vmax=scale[1])
    fig.colorbar(im, ax=a, label=output)
    a.set_ylabel(second.name)


def _lines(a, x_axis, second, columns, y, sel, output) -> None:
    """y over the first axis of the points sel, one line per value of the second axis."""
    xs = np.asarray(x_axis.values)
    xpos = xs if x_axis.numeric else np.arange(len(xs))
    i = _positions(x_axis.values, columns[x_axis.name])
    for sv in second.values if second is not None else [None]:
        m = sel if sv is None else sel & (np.asarray(columns[second.name]) == sv)
        a.plot(xpos, _first_values(i, len(xs), y, m), "o-", ms=3,
               label=None if sv is None else _label(second.name, sv))
    a.set_ylabel(output)
    if second is not None:
        a.legend(fontsize=7)
    a.axhline(0.0, color="k", lw=0.5)
    if not x_axis.numeric:
        a.set_xticks(xpos, xs)


def sweep_figure(path: str | Path, axes: list, columns: dict, output: str, max_panels: int = 12) -> None:
    """One output of a design sweep (tdyn.sweep) over its grid axes [each: .name, .values].

    The first axis is the x axis. A second axis with at most 8 values gives one line per value; with
    more, and both axes numeric, a heatmap of the first two. The remaining axes give one panel per
    combination (at most max_panels; beyond that the rest are held at their first value, as the
    title says). Every heatmap panel shares one colour scale."""
    y = np.asarray(columns[output], dtype=float)
    x_axis = axes[0]
    second = axes[1] if len(axes) > 1 else None
    heat = second is not None and len(second.values) > 8 and x_axis.numeric and second.numeric
    finite = y[np.isfinite(y)]
    scale = (finite.min(), finite.max()) if finite.size else (None, None)
    rest, combos, held = _panels(axes, max_panels)
    ncol = min(3, len(combos))
    nrow = -(-len(combos) // ncol)
    fig, ax = subplots(nrow, ncol, figsize=(5.2 * ncol, 3.9 * nrow), squeeze=False, layout="constrained")
    for a, combo in zip(ax.flat, combos):
        sel = np.ones(y.size, bool)
        for r, v in zip(rest, combo):
            sel &= np.asarray(columns[r.name]) == v
        if heat:
            _heatmap(fig, a, x_axis, second, columns, y, sel, output, scale)
        else:
            _lines(a, x_axis, second, columns, y, sel, output)
        a.set_xlabel(x_axis.name)
        a.grid(alpha=0.3)
        a.set_title(", ".join(_label(r.name, v) for r, v in zip(rest, combo)), fontsize=9)
    for a in list(ax.flat)[len(combos):]:
        a.set_visible(False)
    fig.suptitle(f"{output} over {' x '.join(a.name for a in axes)}{held}")
    save(fig, path)
