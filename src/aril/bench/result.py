"""The result of ``aril bench`` checked against the issue's targets, and as a table."""

from __future__ import annotations

from typing import Any

TARGETS: dict[str, tuple[str, float]] = {
    "monitor_ratio.dae": ("<=", 0.05),
    "monitor_ratio.dae_rollout": ("<=", 0.20),
    "retrain_s": ("<=", 3.0),
    "eval_step_ratio": ("<=", 1.2),
    "physics_floor_ratio": ("<=", 1.6),
    "sweep_floor_ratio": ("<=", 1.6),
    "compute_floor_ratio": ("<=", 1.3),
    "sweep_compute_floor_ratio": ("<=", 1.3),
    "training_floor_ratio.policy": ("<=", 2.0),
    "training_floor_ratio.dae": ("<=", 2.0),
    "training_floor_ratio.dynamics": ("<=", 2.0),
    "peak_rss_mib": ("<", 1536.0),
    # aril serve's page: at least 10 new pictures a second while the robot moves.
    "camera_frame_ms.pick_and_place": ("<=", 100.0),
    "camera_frame_ms.mw_reach": ("<=", 100.0),
    "camera_frame_ms.rs_lift": ("<=", 100.0),
}
"""The issue's targets: field -> (comparison, limit)."""


def _field(result: dict[str, Any], path: str) -> Any:
    v: Any = result
    for part in path.split("."):
        v = v.get(part) if isinstance(v, dict) else None
    return v


def check_targets(result: dict[str, Any]) -> dict[str, dict[str, Any]]:
    """The issue's targets against ``result``: ``{field: {"limit", "value", "met"}}``
    (``met`` is ``None`` when the field was not measured)."""
    out: dict[str, dict[str, Any]] = {}
    for path, (op, limit) in TARGETS.items():
        v = _field(result, path)
        met = None if v is None else (v <= limit if op == "<=" else v < limit)
        out[path] = {"limit": f"{op} {limit:g}", "value": v, "met": met}
    mu = result.get("monitor_us", {})
    if mu:
        roll = mu["dae_rollout"]
        for other in ("mc_dropout_k20", "ensemble"):
            out[f"monitor_us.dae_rollout < monitor_us.{other}"] = {
                "limit": f"< {mu[other]:.1f}",
                "value": roll,
                "met": roll < mu[other],
            }
    return out


# --- the table -------------------------------------------------------------------------------


def _fmt(v: float | None, unit: str = "") -> str:
    if v is None:
        return "-"
    if abs(v) >= 100:
        return f"{v:.0f}{unit}"
    if abs(v) >= 10:
        return f"{v:.1f}{unit}"
    return f"{v:.3g}{unit}"


def _shapes(floor: dict[str, Any]) -> str:
    """A network's layer widths and batch, as ``31-128-128-4 x 256``."""
    return "-".join(str(n) for n in floor["sizes"]) + f" x {floor['batch']}"


def _floor_row(field: str, result: dict[str, Any], src: dict[str, Any]) -> tuple[str, str, str]:
    """A compute-floor ratio's table row, with the physics and training floors it is over."""
    return (
        field,
        _fmt(result[field]),
        f"over {_fmt(src['physics_floor_s'])} s physics + "
        f"{_fmt(src['training_floor_s'])} s training floor",
    )


def format_table(result: dict[str, Any]) -> str:
    """The result as a plain-text table (medians, with the interquartile range)."""
    rows: list[tuple[str, str, str]] = []
    spread = result.get("spread", {})

    def iqr(key: str) -> str:
        s = spread.get(key)
        return f"{_fmt(s['q1'])} - {_fmt(s['q3'])}" if s else ""

    for t, v in result["env_step_us"].items():
        rows.append((f"env_step_us[{t}]", _fmt(v), iqr(f"env_step_us.{t}")))
        phys = result["physics_step_us"][t]
        rows.append((f"physics_step_us[{t}]", _fmt(phys), iqr(f"physics_step_us.{t}")))
        rows.append((f"env_overhead_ratio[{t}]", _fmt(result["env_overhead_ratio"][t]), ""))
    for k, v in result["monitor_us"].items():
        rows.append((f"monitor_us[{k}]", _fmt(v), iqr(f"monitor_us.{k}")))
    for k, v in result["monitor_ratio"].items():
        rows.append((f"monitor_ratio[{k}]", _fmt(v), ""))
    rows.append(("retrain_s", _fmt(result["retrain_s"]), iqr("retrain_s")))
    d = result.get("details", {})
    for net, f in d.get("compute_floor", {}).items():
        rows.append((f"gemm_gflops[{net}]", _fmt(f["gemm_gflops"]), _shapes(f)))
        rows.append(
            (
                f"training_floor_ratio[{net}]",
                _fmt(f["ratio"]),
                f"{_fmt(f['measured_s'])} s over a floor of {_fmt(f['floor_s'])} s",
            )
        )
    rows.append(("eval_step_ratio", _fmt(result["eval_step_ratio"]), iqr("eval_step_ratio")))
    for t, v in (result.get("camera_frame_ms") or {}).items():
        rows.append((f"camera_frame_ms[{t}]", _fmt(v), iqr(f"camera_frame_ms.{t}")))
    own = "  (over its own mj_step time)"
    if "eval" in d:
        rows.append((own, _fmt(d["eval"]["wall_over_own_physics"]), ""))
    t1 = result.get("table1_seed_s")
    if t1:
        for k, v in t1.items():
            rows.append((f"table1_seed_s[{k}]", _fmt(v), ""))
    rows.append(("physics_floor_ratio", _fmt(result.get("physics_floor_ratio")), ""))
    t1d = d.get("table1")
    if t1d:
        rows.append((own, _fmt(t1d["wall_over_own_physics"]), ""))
        if result.get("compute_floor_ratio") is not None:
            rows.append(_floor_row("compute_floor_ratio", result, t1d))
        sw = t1d["sweep"]
        rows.append(
            (
                f"sweep_floor_ratio ({sw['jobs']} jobs, {sw['seeds']} seeds)",
                _fmt(result.get("sweep_floor_ratio")),
                "",
            )
        )
        if result.get("sweep_compute_floor_ratio") is not None:
            rows.append(_floor_row("sweep_compute_floor_ratio", result, sw))
    rows.append(("peak_rss_mib", _fmt(result.get("peak_rss_mib")), ""))
    w = max(len(r[0]) for r in rows)
    lines = [f"{'field':<{w}}  {'median':>9}  interquartile range", "-" * (w + 34)]
    lines += [f"{a:<{w}}  {b:>9}  {c}" for a, b, c in rows]
    lines += ["", "targets:"]
    for name, tgt in result.get("targets", {}).items():
        mark = {True: "met", False: "NOT met", None: "not measured"}[tgt["met"]]
        lines.append(f"  {name} {tgt['limit']}: {_fmt(tgt['value'])} ({mark})")
    b = result["bench"]
    lines += [
        "",
        f"machine: {b['cpu']}, {b['cores']} cores ({b['usable_cores']} usable), "
        f"load {b['load_avg_1m']:.2f}; python {b['python']}, numpy {b['numpy']}, "
        f"torch {b['torch']}, mujoco {b['mujoco']}, gymnasium-robotics "
        f"{b['gymnasium_robotics']}; mode {b['mode']}, {b['seconds']:.0f} s",
    ]
    return "\n".join(lines)
