"""The numbers docs/export.md gives of `bipedsym export`, measured again and written to one result set.

    .venv/bin/python scripts/export_numbers.py            # -> results/export_numbers.json, .md

Three measurements, each the docs' table of it (`markdown`):

- MuJoCo's robot (`bipedsym.model.mjcf`, flat ground, RK4 at 0.5 ms, the default `ContactParams`)
  against bipedsym's simulator: 3 s standing on the servos' PD law driven through the motors (the
  matched ground's `standing` keyframe), 10 s of the walking controller from `walk_start` with the
  matched contact and with MuJoCo's default one, and the first 10 s of the data set's rough ground
  (`DatasetSettings()`: seed 0, 2 cm) as a height field at `HFIELD_DX` and at 1 cm; a fall is the
  first sample beyond `FallLimits()`, as `simulate` has it.
- The physics' step (`PhysicsModel.to_casadi(sx=True)`: 10 RK4 substeps, each solve written out) as
  ONNX through `bipedsym.pipeline.onnx_graph`: its nodes, bytes, onnxruntime's time to load and run
  it once (this machine's, `cpu_count` recorded), its error on the export's check, and the bytes of
  the C the export writes instead (`export.model_c_sources`): why `export.NO_ONNX_PHYSICS`.
- The ONNX checks of the committed models (`export.check_model_onnx` on `export.model_step`'s rows):
  the largest error at the walk and `export.CHECK_SHIFT` m along x, and the dtype's spacing there.

The run's time and the machine's CPU count are recorded with the numbers (the physics ONNX takes
most of it); needs the `[bench]` (MuJoCo) and `[export]` (onnx, onnxruntime) extras. ``--render``
measures nothing and writes the Markdown again from the JSON. tests/test_export.py checks that the
Markdown is this script's rendering of the JSON and that docs/export.md includes it.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from pathlib import Path

import numpy as np

from bipedsym import FallLimits, JointCommand, Params, Terrain, _io, model, simulate
from bipedsym.control.walking import WalkGains, WalkingController
from bipedsym.model.equations import COORDINATES
from bipedsym.sim.ground import ContactParams
from bipedsym.sim.run import SAMPLE_DT

ROOT = Path(__file__).resolve().parents[1]
NAMES = ("export_numbers.json", "export_numbers.md")
FORMAT = "bipedsym.export_numbers/1"
#: The walks' and the standing's durations, s; the speed and mean height are taken from SETTLED s on.
STAND_S, WALK_S, SETTLED = 3.0, 10.0, 2.0
#: The committed models whose ONNX checks are recorded, by their folder under results/.
CHECKED = {"surrogate": "models", "state_model": "state_model", "state_model_causal": "state_model_causal",
           "rollout_model": "rollout_model", "neural_sim": "neural_sim"}
ANGLES = COORDINATES[2:]


def _fall(q: np.ndarray, t: np.ndarray, p: Params, terrain: Terrain) -> float | None:
    """The first time (s) the torso is below `FallLimits().min_height` of l1 + l2 + r0 above the ground
    under it or leans beyond its `max_tilt`; None if it never is."""
    limits = FallLimits()
    low = q[:, 1] - terrain.height(q[:, 0]) < limits.min_height * (p.l1 + p.l2 + p.r0)
    bad = np.flatnonzero(low | (np.abs(q[:, 2]) > limits.max_tilt))
    return float(t[bad[0]]) if len(bad) else None


def _walk_summary(t, q, p, terrain, steps) -> dict:
    """Steps, fall time, speed over SETTLED..end (m/s), mean torso height over it (m), x0 at 4 s (m)."""
    fell = _fall(q, t, p, terrain)
    later = t >= SETTLED - 1e-9
    at4 = int(np.argmin(np.abs(t - 4.0)))
    return {"fell_at_s": fell, "steps": None if fell is not None else int(steps),
            "speed_m_s": None if fell is not None else float((q[-1, 0] - q[later][0, 0]) / (t[-1] - t[later][0])),
            "mean_height_m": None if fell is not None else float(q[later, 1].mean()), "x0_at_4s_m": float(q[at4, 0])}


def mujoco_comparison() -> dict:
    """Standing and walking on MuJoCo's robot against bipedsym's simulator (see the module docstring)."""
    import mujoco

    from bipedsym.model import mjcf as mj
    from bipedsym.pipeline.dataset import DatasetSettings, make_terrain

    p, cp, flat = Params(), ContactParams(), Terrain.flat()
    matched = mj.spec(p, contact=cp, motors=True).compile()
    default = mj.spec(p, motors=True).compile()
    out: dict = {"mujoco": mujoco.__version__, "integrator": "RK4", "step_dt_s": float(matched.opt.timestep),
                 "contact": cp.as_dict()}

    # standing on the servos' PD law, through the motors
    q0 = mj.from_qpos(matched.key("standing").qpos)
    command = JointCommand(list(q0[3:]), kp=mj.KP, kd=mj.KD)
    _, q_mj, _ = mj.drive(matched, lambda t, q, qd: command, q0, np.zeros(7), STAND_S)
    ours = simulate(p, flat, lambda t, q, qd: command, q0, np.zeros(7), STAND_S, contact=cp)

    def standing(q_end, q_start):
        tips, start = model.foot_positions(q_end, p), model.foot_positions(q_start, p)
        return {"tips_below_ground_mm": [float(-1e3 * tips[1]), float(-1e3 * tips[3])],
                "torso_height_m": float(q_end[1]),
                "tips_slide_mm": float(1e3 * max(abs(tips[0] - start[0]), abs(tips[2] - start[2])))}

    out["standing"] = {"duration_s": STAND_S, "bipedsym": standing(ours.q[-1], q0),
                       "mujoco_matched": standing(q_mj[-1], q0)}

    # the walking controller on flat ground, from walk_start
    walks: dict = {}
    qs: dict = {}
    for name, m in (("mujoco_matched", matched), ("mujoco_default", default)):
        start = mj.from_qpos(m.key("walk_start").qpos)  # the default contact's a tip radius up
        controller = WalkingController(p, flat)
        t, qs[name], _ = mj.drive(m, controller, start, mj.from_qpos(m.key("walk_start").qvel), WALK_S)
        walks[name] = _walk_summary(t, qs[name], p, flat, controller.steps)
    q0, qd0 = _start(p, flat)
    controller = WalkingController(p, flat)
    ours = simulate(p, flat, controller, q0, qd0, WALK_S, contact=cp)
    q_ours = np.vstack([q0, ours.q])  # simulate's rows start one sample in; drive's at 0
    walks["bipedsym"] = _walk_summary(np.r_[0.0, ours.t], q_ours, p, flat, controller.steps)
    first = slice(0, round(1.0 / SAMPLE_DT) + 1)
    for name in ("mujoco_matched", "mujoco_default"):
        rms = np.sqrt(np.mean((qs[name][first, 2:] - q_ours[first, 2:]) ** 2, axis=0))
        walks[name]["first_second_angle_rms_rad"] = dict(zip(ANGLES, rms.tolist(), strict=True))
    out["flat_walk"] = {"duration_s": WALK_S, **walks}

    # the data set's rough ground as a height field
    settings = DatasetSettings()  # the data set's terrain (its roughness full at 80 % of its walk), walked WALK_S
    terrain = make_terrain(settings, WalkGains().speed)
    rough: dict = {"terrain": {"seed": settings.seed, "amplitude_m": settings.amplitude,
                               "dataset_duration_s": settings.duration}, "duration_s": WALK_S}
    controller = WalkingController(p, terrain)
    ours = simulate(p, terrain, controller, *_start(p, terrain), WALK_S, contact=cp)
    rough["bipedsym"] = _walk_summary(np.r_[0.0, ours.t], np.vstack([_start(p, terrain)[0], ours.q]), p, terrain,
                                      controller.steps)
    for dx in (mj.HFIELD_DX, 0.01):
        m = mj.spec(p, contact=cp, motors=True, terrain=terrain, hfield_dx=dx).compile()
        tips = [m.geom(f"tip_{side}").id for side in ("L", "R")]
        counts = {"touching": 0, "two_or_more": 0}

        def observe(d, tips=tips, counts=counts):
            geoms = d.contact.geom[: d.ncon]
            for g in tips:
                n = int(np.sum(geoms == g))
                counts["touching"] += n > 0
                counts["two_or_more"] += n > 1

        controller = WalkingController(p, terrain)
        t, q, _ = mj.drive(m, controller, *_start(p, terrain), WALK_S, observe=observe)
        entry = _walk_summary(t, q, p, terrain, controller.steps)
        entry["touching_tip_samples_on_two_triangles"] = counts["two_or_more"] / max(counts["touching"], 1)
        rough["mujoco_matched_hfield" if dx == mj.HFIELD_DX else "mujoco_matched_fine_hfield"] = {"hfield_dx_m": dx,
                                                                                                   **entry}
    out["rough_walk"] = rough
    return out


def _start(p: Params, terrain: Terrain):
    from bipedsym.control.walking import start_state

    return start_state(p, terrain)


def physics_onnx() -> dict:
    """The physics' step (`PhysicsModel`, 10 substeps) as ONNX: its size, onnxruntime's time to load and run
    it once, its error on the export's check, and the C the export writes instead."""
    from bipedsym.learn.physics_model import PhysicsModel
    from bipedsym.pipeline import export
    from bipedsym.pipeline.onnx_graph import Graph, run

    physics = PhysicsModel(Params(), dt=SAMPLE_DT)
    dt, n_sub = physics.step_settings()
    f = physics.to_casadi(dt=dt, n_sub=n_sub, sx=True)
    step = export.model_step(physics)
    out: dict = {"substeps": n_sub, "dt_s": dt, "sx_instructions": int(f.n_instructions())}
    for dtype in ("float64", "float32"):
        g = Graph(dtype)
        ins = [g.input(f.name_in(i), f.size1_in(i)) for i in range(f.n_in())]
        for i, o in enumerate(g.function(f, ins, "physics")):
            g.output(f.name_out(i), o, f.size1_out(i))
        proto = g.model("physics_step", "the physics' step written out", {}, "export_numbers")
        data = proto.SerializeToString()
        entry = {"nodes": len(proto.graph.node), "bytes": len(data)}
        if dtype == "float64":
            names = list(f.name_out())
            t0 = time.perf_counter()
            got = run(data, step["inputs"], names, dtype)  # load and run once, on the check's rows
            entry["onnxruntime_load_and_run_s"] = time.perf_counter() - t0
            entry["max_error_of_range"] = export.step_error(dict(zip(names, got, strict=True)), step, dtype)
        out[dtype] = entry
    source, header = export.model_c_sources(step)
    out["c_bytes"] = {"source": len(source.encode()), "header": len(header.encode())}
    return out


def onnx_checks() -> dict:
    """Each committed model's ONNX check in both dtypes: the largest error (`export.step_error`) over the
    rows at the walk and those `export.CHECK_SHIFT` m along, and the dtype's spacing (`dtype_spacing`)."""
    from bipedsym.pipeline import export
    from bipedsym.pipeline.onnx_graph import run

    out: dict = {"shift_m": export.CHECK_SHIFT, "tolerance": export.MODEL_TOLERANCE,
                 "rounding_spacings": export.ROUNDING_SPACINGS}
    for name, folder in CHECKED.items():
        m = export.load_model(ROOT / "results" / folder)
        step = export.model_step(m)
        n = len(next(iter(step["inputs"].values())))
        far = np.arange(n) >= n - n // 2 if name != "surrogate" else np.zeros(n, bool)
        entry = {}
        for dtype in ("float64", "float32"):
            names = list(step["reference"])
            data = export.model_onnx(m, step, dtype).SerializeToString()
            got = dict(zip(names, run(data, step["inputs"], names, dtype), strict=True))
            part = {}
            for where, rows in (("at_walk", ~far), ("shifted", far)):
                if rows.any():
                    part[where] = export.step_error({k: v[rows] for k, v in got.items()}, step, dtype,
                                                    {k: v[rows] for k, v in step["reference"].items()})
            part["spacing_of_range"] = export.dtype_spacing(step, dtype)
            entry[dtype] = part
        out[name] = entry
    return out


def measure() -> dict:
    """Every number of the result set (the JSON)."""
    t0 = time.perf_counter()
    numbers = {"format": FORMAT, "written_by": "scripts/export_numbers.py",
               "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version()},
               "mujoco_comparison": mujoco_comparison(), "physics_onnx": physics_onnx(), "onnx_checks": onnx_checks()}
    numbers["run_s"] = time.perf_counter() - t0
    return numbers


def _mm(v) -> str:
    return f"{v:.2f}"


def _or_fell(entry: dict, key: str, fmt: str) -> str:
    return f"fell at {entry['fell_at_s']:.2f} s" if entry["fell_at_s"] is not None else format(entry[key], fmt)


def markdown(n: dict) -> str:
    """The docs' tables of the numbers `measure` gives (docs/export.md includes them)."""
    c = n["mujoco_comparison"]
    s, w, r = c["standing"], c["flat_walk"], c["rough_walk"]
    ours, mine = s["bipedsym"], s["mujoco_matched"]
    b, mm, md = w["bipedsym"], w["mujoco_matched"], w["mujoco_default"]

    def rms(entry):
        v = entry["first_second_angle_rms_rad"].values()
        return f"{min(v):.3f}-{max(v):.3f} rad"

    hf, fine = r["mujoco_matched_hfield"], r["mujoco_matched_fine_hfield"]
    lines = [
        f"MuJoCo {c['mujoco']}, flat ground, {c['integrator']} at {c['step_dt_s'] * 1e3:g} ms in both, the default "
        f"`ContactParams` (`scripts/export_numbers.py`, `results/export_numbers.json`):",
        "",
        "| | bipedsym | MuJoCo, matched contact | MuJoCo, default contact |",
        "|---|---|---|---|",
        f"| standing {s['duration_s']:g} s (`standing` keyframe, the servos' PD law through the motors): tips below "
        f"the ground | {_mm(ours['tips_below_ground_mm'][0])}, {_mm(ours['tips_below_ground_mm'][1])} mm | "
        f"{_mm(mine['tips_below_ground_mm'][0])}, {_mm(mine['tips_below_ground_mm'][1])} mm | |",
        f"| the same: torso height; tips' slide | {ours['torso_height_m']:.5f} m; {_mm(ours['tips_slide_mm'])} mm | "
        f"{1e3 * (mine['torso_height_m'] - ours['torso_height_m']):+.2f} mm; {_mm(mine['tips_slide_mm'])} mm | |",
        f"| the walking controller, {w['duration_s']:g} s from `walk_start`: steps | {_or_fell(b, 'steps', 'd')} | "
        f"{_or_fell(mm, 'steps', 'd')} | {_or_fell(md, 'steps', 'd')} |",
        f"| the same: speed over {SETTLED:g}-{w['duration_s']:g} s; mean torso height | "
        + " | ".join("fell" if e["fell_at_s"] is not None else f"{e['speed_m_s']:.3f} m/s; {e['mean_height_m']:.3f} m"
                     for e in (b, mm)) + " | |",
        f"| the same: x0 at 4 s | {b['x0_at_4s_m']:.2f} m | {mm['x0_at_4s_m']:.2f} m | |",
        f"| the same: joint angles over the first second, RMS difference | | {rms(mm)} | {rms(md)} |",
        f"| the first {r['duration_s']:g} s of the data set's rough ground (seed {r['terrain']['seed']}, "
        f"{r['terrain']['amplitude_m'] * 100:g} cm), height field every {hf['hfield_dx_m'] * 100:g} cm: steps; "
        f"speed | {_or_fell(r['bipedsym'], 'steps', 'd')}; {_or_fell(r['bipedsym'], 'speed_m_s', '.3f')} m/s | "
        f"{_or_fell(hf, 'steps', 'd')}; {_or_fell(hf, 'speed_m_s', '.3f')} m/s | |",
        f"| the same, a touching tip on two grid triangles (of the samples) | | "
        f"{100 * hf['touching_tip_samples_on_two_triangles']:.0f} % | |",
        f"| the same on a {fine['hfield_dx_m'] * 100:g} cm grid: steps | | {_or_fell(fine, 'steps', 'd')} | |",
        "",
    ]
    ph = n["physics_onnx"]
    f64, f32 = ph["float64"], ph["float32"]
    lines += [
        f"The physics' step as ONNX ({ph['substeps']} RK4 substeps of 4 stages, each 7x7 solve written out by "
        f"CasADi's SX solve): {f64['nodes']:,} nodes, {f64['bytes'] / 1e6:.1f} MB in float64 "
        f"({f32['bytes'] / 1e6:.1f} MB in float32); onnxruntime took {f64['onnxruntime_load_and_run_s']:.0f} s to "
        f"load and run it once (on the machine that wrote these numbers, {n['machine']['cpu_count']} CPUs), within "
        f"{f64['max_error_of_range']:.1g} of the step; the C the export writes instead is "
        f"{ph['c_bytes']['source'] / 1e3:.0f} kB.",
        "",
        f"The ONNX checks of the committed models (`check_model_onnx`: the largest error beyond "
        f"{n['onnx_checks']['rounding_spacings']} spacings of the dtype, as a fraction of each output's increment "
        f"range; rows at the walk and {n['onnx_checks']['shift_m']:g} m along x; spacing: the dtype's spacing at "
        f"the largest output, as that fraction; allowance: the {n['onnx_checks']['rounding_spacings']} spacings "
        f"within which an error counts 0, as that fraction: an error below it is not seen):",
        "",
        "| model | float64 | float32 at the walk | float32 at "
        f"{n['onnx_checks']['shift_m']:g} m | float32 spacing | float32 allowance |",
        "|---|---|---|---|---|---|",
    ]
    spacings = n["onnx_checks"]["rounding_spacings"]
    for name in CHECKED:
        e = n["onnx_checks"][name]
        d64, d32 = e["float64"], e["float32"]
        worst64 = max(v for k, v in d64.items() if k != "spacing_of_range")
        lines.append(f"| {name} | {worst64:.1g} | {d32['at_walk']:.1g} | "
                     + (f"{d32['shifted']:.1g}" if "shifted" in d32 else "(no x: inputs over the training ranges)")
                     + f" | {d32['spacing_of_range']:.1g} | {spacings * d32['spacing_of_range']:.1g} |")
    lines += ["", f"This run took {n['run_s']:.0f} s on the machine that wrote it ({n['machine']['cpu_count']} CPUs, "
                  f"Python {n['machine']['python']})."]
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "results", help="folder of the result set (results/)")
    parser.add_argument("--render", action="store_true",
                        help="measure nothing: render the Markdown again from the JSON in --out (after a change of "
                             "`markdown`), the JSON kept byte for byte")
    args = parser.parse_args(argv)
    if args.render:
        raw = (args.out / NAMES[0]).read_bytes()  # (a missing file: FileNotFoundError naming it)
        numbers = _io.loads(raw)
        if not isinstance(numbers, dict) or numbers.get("format") != FORMAT:
            parser.error(f"{args.out / NAMES[0]} is not a {FORMAT} file; run without --render to measure")
    else:
        numbers = _io.json_safe(measure())
        raw = _io.json_bytes(numbers)
    with _io.result_set(args.out, NAMES, tag="export_numbers") as stage:
        _io.write_bytes(stage / NAMES[0], raw)
        _io.write_text(stage / NAMES[1], markdown(numbers))
    print(markdown(numbers), end="")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
