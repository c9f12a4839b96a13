"""Plots of a recorded run (paper Figs. 7-9 and the valve angle) as PNG files; non-interactive (Agg).

Mission analysis over the topic-generic recording layer (:mod:`coman_valve_ros.recording`); no rclpy:
messages are decoded from the bag's own ``ros2msg`` schemas (``mcap_ros2.decoder.DecoderFactory``), so any bag
recorded by the project can be plotted without a ROS installation. Produced files:

- ``fig7_wrist_forces_rotate.png``: wrist forces of both hands (/coman/wrist/{left,right}/wrench, in
  the F/T sensor frames [N]) and the update law's ``e_x`` [mm] and ``k_x_d`` [N/m] (Eq. 6, from
  /coman/impedance/state) during phase 'rotate' (whole run, marked as such, if no 'rotate' was seen).
- ``fig8_stiffness_right.png``, ``fig9_stiffness_left.png`` (the paper's order): desired (blue, dashed)
  vs realized (red, solid) translational stiffness diagonal k_xx, k_yy, k_zz [N/m] of each arm
  (ArmImpedance.desired/realized_stiffness, 6x6 row-major, in ArmImpedance.frame_id), Rotate shaded.
- ``valve_angle.png``: valve angle [deg] from /coman/sim/ground_truth/valve.
- Fig. 10 compares runs: :func:`plot_update_law_comparison` (``bag_plot --compare``) puts e_x and k_x_d of the
  first Rotate of several bags (e.g. two valve frictions) on common axes.

Whatever a figure needs and the bag lacks is listed in :attr:`PlotReport.missing` (and no file is
written for a figure with no data at all).
"""
from __future__ import annotations

from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from coman_valve_ros import names
from coman_valve_ros.interfaces import ArmPhase

from coman_valve_ros.tools.progress import progress_bar
from coman_valve_ros.recording import BagReader

PHASE_ROTATE = ArmPhase.ROTATE.value
DIAG = (0, 7, 14)  # k_xx, k_yy, k_zz in a row-major 6x6


@dataclass
class PlotReport:
    """Files written and, in words, what was missing."""

    paths: list[Path] = field(default_factory=list)
    missing: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)
    rotate_windows: list[tuple[float, float]] = field(default_factory=list)  # [s] bag time
    counts: dict[str, int] = field(default_factory=dict)  # messages decoded per topic
    #: median realized / desired translational stiffness diagonal during Rotate, per arm and axis of the
    #: ArmImpedance frame (the hand frames in Rotate) [-]; {} = no Rotate in the bag
    stiffness_ratio_rotate: dict[str, dict[str, float]] = field(default_factory=dict)


@dataclass
class _Series:
    t: list[float] = field(default_factory=list)
    v: list[Any] = field(default_factory=list)


def bag_decoders(reader: BagReader, wanted: set[str]) -> dict[str, Callable[[bytes], Any]]:
    """A CDR decoder per wanted topic that has a ``ros2msg`` schema in the bag."""
    from mcap.records import Schema
    from mcap_ros2.decoder import DecoderFactory

    factory = DecoderFactory()
    out = {}
    for schema_id, (topic, info) in enumerate(sorted(reader.summary().topics.items()), start=1):
        if topic in wanted and info.schema_encoding == 'ros2msg' and info.schema_text:
            schema = Schema(id=schema_id, name=info.type_name, encoding='ros2msg', data=info.schema_text.encode())
            decoder = factory.decoder_for(info.message_encoding, schema)
            if decoder is not None:
                out[topic] = decoder
    return out


def _load(path: str | Path, recover: bool) -> tuple[dict[str, _Series], list[str], Path]:
    """Decoded series of the topics the plots need; times in [s] from the bag's first message."""
    wanted = {names.WRIST_WRENCH['left'], names.WRIST_WRENCH['right'], names.IMPEDANCE_STATE,
              names.GROUND_TRUTH_VALVE}
    reader = BagReader(path, recover=recover)
    decoders = bag_decoders(reader, wanted)
    series: dict[str, _Series] = defaultdict(_Series)
    summary = reader.summary()
    t0: int | None = summary.start_ns
    total = sum(info.count for topic, info in summary.topics.items() if topic in decoders)
    for raw in progress_bar(reader.messages(set(decoders)), total, f'reading {Path(path).name}', 'msg'):
        t0 = raw.log_time if t0 is None else t0
        msg = decoders[raw.topic](raw.data)
        s = series[raw.topic]
        s.t.append((raw.log_time - t0) * 1e-9)
        if raw.topic == names.IMPEDANCE_STATE:
            s.v.append((msg.phase, float(msg.e_x), float(msg.k_x_d),
                        [msg.left.desired_stiffness[i] for i in DIAG],
                        [msg.left.realized_stiffness[i] for i in DIAG],
                        [msg.right.desired_stiffness[i] for i in DIAG],
                        [msg.right.realized_stiffness[i] for i in DIAG],
                        msg.left.frame_id, msg.right.frame_id))
        elif raw.topic == names.GROUND_TRUTH_VALVE:
            s.v.append(float(msg.angle))
        else:
            f = msg.wrench.force
            s.v.append((float(f.x), float(f.y), float(f.z)))
    problems = [str(p) for p in reader.result.problems]
    return dict(series), problems, reader.mcap_path


def _rotate_windows(t: np.ndarray, phases: list[str]) -> list[tuple[float, float]]:
    """[start, end] [s] of every contiguous run of phase 'rotate'."""
    windows, start = [], None
    for ti, ph in zip(t, phases):
        if ph == PHASE_ROTATE and start is None:
            start = ti
        elif ph != PHASE_ROTATE and start is not None:
            windows.append((start, ti))
            start = None
    if start is not None:
        windows.append((start, t[-1]))
    return windows


def _in_windows(t: np.ndarray, windows: list[tuple[float, float]]) -> np.ndarray:
    mask = np.zeros(t.shape, bool)
    for a, b in windows:
        mask |= (t >= a) & (t <= b)
    return mask


class _Saver:
    """Writes figures into one folder and lists them in the report."""

    def __init__(self, plt: Any, out: Path, report: PlotReport) -> None:
        self.plt, self.out, self.report = plt, out, report

    def __call__(self, fig: Any, name: str) -> None:
        fig.tight_layout()
        target = self.out / name
        fig.savefig(target, dpi=110)
        self.plt.close(fig)
        self.report.paths.append(target)


def plot_bag_report(path: str | Path, out_dir: str | Path | None = None,
                    recover: bool = False) -> PlotReport:
    """Write the PNGs for the bag at ``path`` into ``out_dir`` (default ``<bag dir>/plots``)."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    series, problems, mcap_path = _load(path, recover)
    out = Path(out_dir) if out_dir is not None else mcap_path.parent / 'plots'
    out.mkdir(parents=True, exist_ok=True)
    report = PlotReport(problems=problems, counts={t: len(v.t) for t, v in series.items()})
    save = _Saver(plt, out, report)
    windows = _rotate_phase(series, report)
    report.stiffness_ratio_rotate = stiffness_ratios(series, windows)
    _fig7(plt, series, windows, report, save)
    _fig8_9(plt, series, windows, report, save)
    _valve_angle(plt, series, windows, report, save)
    return report


def _rotate_phase(series: dict[str, _Series], report: PlotReport) -> list[tuple[float, float]]:
    """The Rotate windows [s] of the impedance state (noted in ``report``); [] = unknown or none."""
    imp = series.get(names.IMPEDANCE_STATE)
    if imp is None:
        report.missing.append(f'Fig. 7: {names.IMPEDANCE_STATE} not in bag: no e_x / k_x_d, and the '
                              'Rotate phase is unknown (forces shown over the whole run)')
        return []
    windows = _rotate_windows(np.asarray(imp.t), [v[0] for v in imp.v])
    report.rotate_windows = list(windows)
    if not windows:
        report.missing.append(f'Fig. 7: no phase {PHASE_ROTATE!r} in {names.IMPEDANCE_STATE}; '
                              'showing the whole run')
    return windows


def stiffness_ratios(series: dict[str, _Series], windows: list[tuple[float, float]]) -> dict[str, dict[str, float]]:
    """Median realized / desired stiffness diagonal (k_xx, k_yy, k_zz) of each arm over the samples inside the
    Rotate ``windows`` [-] (samples with a desired value <= 0 are left out); {} without Rotate samples."""
    imp = series.get(names.IMPEDANCE_STATE)
    if imp is None or not windows:
        return {}
    inside = _in_windows(np.asarray(imp.t), windows)
    out: dict[str, dict[str, float]] = {}
    for side, d_idx, r_idx in (('left', 3, 4), ('right', 5, 6)):
        desired = np.array([v[d_idx] for v in imp.v], dtype=float)[inside]
        realized = np.array([v[r_idx] for v in imp.v], dtype=float)[inside]
        ratios = {}
        for k, axis in enumerate('xyz'):
            ok = desired[:, k] > 0.0 if desired.size else np.zeros(0, bool)
            if ok.any():
                ratios[axis] = round(float(np.median(realized[ok, k] / desired[ok, k])), 3)
        if ratios:
            out[side] = ratios
    return out


def _window_mask(t: np.ndarray, windows: list[tuple[float, float]]) -> np.ndarray:
    """Samples inside the windows; all of them when there are none."""
    return _in_windows(t, windows) if windows else np.ones(t.shape, bool)


def _fig7(plt: Any, series: dict[str, _Series], windows: list[tuple[float, float]], report: PlotReport,
          save: _Saver) -> None:
    """Fig. 7: wrist forces, e_x and k_x_d during Rotate."""
    wl, wr = names.WRIST_WRENCH['left'], names.WRIST_WRENCH['right']
    for topic in (wl, wr):
        if topic not in series:
            report.missing.append(f'Fig. 7: {topic} not in bag')
    imp = series.get(names.IMPEDANCE_STATE)
    if imp is None and wl not in series and wr not in series:
        return
    fig, axes = plt.subplots(4, 1, figsize=(9, 10), sharex=True)
    axes[0].set_title('Fig. 7: Rotate phase' if windows else 'Fig. 7 (no Rotate phase found: whole run)')
    for ax, topic, side in ((axes[0], wl, 'left'), (axes[1], wr, 'right')):
        _plot_forces(ax, topic, series.get(topic), windows)
        ax.set_ylabel(f'{side} wrist force [N]')
    _plot_update_law(axes[2:], imp, windows)
    axes[2].set_ylabel('e_x [mm]')
    axes[3].set_ylabel('k_x_d [N/m]')
    axes[3].set_xlabel('bag time [s]')
    for ax in axes:
        ax.grid(True, alpha=0.3)
    save(fig, 'fig7_wrist_forces_rotate.png')


def _plot_forces(ax: Any, topic: str, s: _Series | None, windows: list[tuple[float, float]]) -> None:
    """One wrist's force components and norm [N] (in the Rotate windows)."""
    if s is None:
        ax.text(0.5, 0.5, f'{topic} not recorded', ha='center', transform=ax.transAxes)
        return
    t, f = np.asarray(s.t), np.asarray(s.v)
    mask = _window_mask(t, windows)
    for k, axis in enumerate('xyz'):
        ax.plot(t[mask], f[mask, k], '.', ms=1.5, label=f'F{axis}')
    ax.plot(t[mask], np.linalg.norm(f[mask], axis=1), 'k.', ms=1.0, label='|F|')
    ax.legend(loc='upper right', fontsize=8, markerscale=5)


def _plot_update_law(axes: Any, imp: _Series | None, windows: list[tuple[float, float]]) -> None:
    """e_x [mm] and k_x_d [N/m] of Eq. (6) on two axes (in the Rotate windows)."""
    if imp is None:
        for ax in axes:
            ax.text(0.5, 0.5, f'{names.IMPEDANCE_STATE} not recorded', ha='center', transform=ax.transAxes)
        return
    t_imp = np.asarray(imp.t)
    mask = _window_mask(t_imp, windows)
    e_x = np.array([v[1] for v in imp.v]) * 1e3
    k_x = np.array([v[2] for v in imp.v])
    axes[0].plot(t_imp[mask], e_x[mask], '.', ms=2)
    axes[1].plot(t_imp[mask], k_x[mask], '.', ms=2)


def _fig8_9(plt: Any, series: dict[str, _Series], windows: list[tuple[float, float]], report: PlotReport,
            save: _Saver) -> None:
    """Figs. 8-9: desired vs realized translational stiffness of each arm, Rotate shaded."""
    imp = series.get(names.IMPEDANCE_STATE)
    if imp is None:
        report.missing.append(f'Figs. 8-9: {names.IMPEDANCE_STATE} not in bag')
        return
    t_imp = np.asarray(imp.t)
    # Paper: Fig. 8 = right arm (Sigma_R), Fig. 9 = left arm; desired blue dashed, realized red solid.
    for fig_no, side, d_idx, r_idx, f_idx in ((8, 'right', 5, 6, 8), (9, 'left', 3, 4, 7)):
        desired = np.array([v[d_idx] for v in imp.v])
        realized = np.array([v[r_idx] for v in imp.v])
        frames = sorted({v[f_idx] for v in imp.v if v[f_idx]})
        fig, axes = plt.subplots(3, 1, figsize=(9, 8), sharex=True)
        axes[0].set_title(f'Fig. {fig_no}: {side} arm translational stiffness '
                          f'(frame {", ".join(frames) or "?"})')
        for k, axis in enumerate('xyz'):
            axes[k].plot(t_imp, desired[:, k], 'b--', label='desired')
            axes[k].plot(t_imp, realized[:, k], 'r-', label='realized')
            for a, b in windows:
                axes[k].axvspan(a, b, color='0.9', zorder=0)
            axes[k].set_ylabel(f'k_{axis}{axis} [N/m]')
            axes[k].grid(True, alpha=0.3)
            axes[k].legend(loc='upper right', fontsize=8)
        axes[2].set_xlabel('bag time [s] (grey: Rotate)')
        save(fig, f'fig{fig_no}_stiffness_{side}.png')


def _valve_angle(plt: Any, series: dict[str, _Series], windows: list[tuple[float, float]], report: PlotReport,
                 save: _Saver) -> None:
    """The simulator's ground-truth valve angle [deg], Rotate shaded."""
    valve = series.get(names.GROUND_TRUTH_VALVE)
    if valve is None:
        report.missing.append(f'valve angle: {names.GROUND_TRUTH_VALVE} not in bag (record it to plot '
                              'the ground-truth valve angle)')
        return
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(valve.t, np.degrees(valve.v))
    for a, b in windows:
        ax.axvspan(a, b, color='0.9', zorder=0)
    ax.set_title('valve angle (simulator ground truth)')
    ax.set_xlabel('bag time [s] (grey: Rotate)')
    ax.set_ylabel('angle [deg]')
    ax.grid(True, alpha=0.3)
    save(fig, 'valve_angle.png')


def first_rotate_update_law(path: str | Path, recover: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Eq. (6) in the first Rotate of the bag at ``path``: (time since the Rotate began [s], e_x [m], k_x_d
    [N/m]); empty arrays when the bag has no Rotate."""
    series, _, _ = _load(path, recover)
    imp = series.get(names.IMPEDANCE_STATE)
    if imp is None:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    t = np.asarray(imp.t)
    windows = _rotate_windows(t, [v[0] for v in imp.v])
    if not windows:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    a, b = windows[0]
    phases = np.array([v[0] for v in imp.v])
    inside = (t >= a) & (t <= b) & (phases == PHASE_ROTATE)    # (b is the first sample after it, if any)
    e_x = np.array([v[1] for v in imp.v])[inside]
    k_x = np.array([v[2] for v in imp.v])[inside]
    return t[inside] - a, e_x, k_x


def plot_update_law_comparison(bags: dict[str, str | Path], out: str | Path) -> Path:
    """Fig. 10: e_x [mm] and k_x_d [N/m] of Eq. (6) over the first Rotate of each bag (``{label: path}``, e.g.
    the valve friction of each run), on common axes; writes ``out`` (a PNG path) and returns it. Raises
    ValueError when a bag has no Rotate."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    axes[0].set_title('Fig. 10: Eq. (6) in the first Rotate of each run')
    for label, path in bags.items():
        t, e_x, k_x = first_rotate_update_law(path)
        if t.size == 0:
            plt.close(fig)
            raise ValueError(f'{path}: no Rotate in {names.IMPEDANCE_STATE}')
        axes[0].plot(t, e_x * 1e3, '.', ms=2, label=label)
        axes[1].plot(t, k_x, '.', ms=2, label=label)
    axes[0].set_ylabel('e_x [mm]')
    axes[1].set_ylabel('k_x_d [N/m]')
    axes[1].set_xlabel('time since the Rotate began [s]')
    for ax in axes:
        ax.grid(True, alpha=0.3)
        ax.legend(loc='best', fontsize=8, markerscale=5)
    target = Path(out)
    target.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(target, dpi=110)
    plt.close(fig)
    return target


def plot_bag(path: str | Path, out_dir: str | Path | None = None, recover: bool = False) -> list[Path]:
    """Write the PNGs (see module docstring); returns their paths. Use :func:`plot_bag_report` to also
    get the list of what was missing."""
    return plot_bag_report(path, out_dir, recover).paths
