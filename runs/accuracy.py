"""The accuracy of a calibration: its statistics ⊕ the engine knobs' bias, measured.

The knobs' bias of θ_dyn and Γ0 is measured by ``avalanche bench dem --parts knobs``
(every setting over seeds, against dt = 0.005 τ and 20 iterations) and stored in
``runs/bench/results/dem/bench_knobs.json``. A run whose scene is that bench's scene
with the same engine knobs gets, for each value, the total error

    √(statistical² + bias² + bias_error²)

(the bias is not resolved by the bench: its own error is added, not hidden); any other
scene or knob setting has no measured bias, and says so.
"""
from __future__ import annotations

import json
import math
from pathlib import Path

KNOBS = Path(__file__).resolve().parent / "bench" / "results" / "dem" / "bench_knobs.json"


def _engine(scene):
    e = scene.engine
    return dict(dt=e.dt, iterations=e.iterations, collision_slop=e.collision_slop,
                collision_bias=e.collision_bias)


def knob_bias(scene, path=KNOBS):
    """The bench's bias of θ_dyn (deg) and Γ0 (relative) for ``scene``'s knobs, or None.

    Returns dict(theta_dyn=(bias, error), gamma0=(bias, error), setting, seeds,
    source) when ``scene`` is the bench's scene (same scene name) run with the knobs
    of one of its settings, else None.
    """
    from dem import load_scene
    from runs import scene_path

    if scene is None or not Path(path).is_file():
        return None
    bench = json.loads(Path(path).read_text())
    name = Path(bench["scene"]).stem          # a bundled scene, wherever the suite lives
    if name != scene.name or not scene_path(name).is_file():
        return None
    base = load_scene(scene_path(name))
    for row in bench["rows"]:
        knobs = dict(_engine(base), **row.get("engine", {}))
        if knobs != _engine(scene) or row["setting"] == bench["reference"]:
            continue
        th, g0 = row["obs"]["theta_dyn"], row["obs"]["gamma0"]
        return dict(theta_dyn=(th["bias"], th["bias_err"]), gamma0=(g0["bias"], g0["bias_err"]),
                    setting=row["setting"], seeds=bench["seeds"], reference=bench["reference"],
                    source=f"{Path(path).relative_to(Path(path).parents[4])} "
                           f"({bench['command'].split(' --out')[0]}, seeds "
                           f"{bench['seeds'][0]}-{bench['seeds'][-1]})")
    return None


def total_error(statistical, bias):
    """√(statistical² + bias² + bias_error²); ``bias`` = (bias, its error)."""
    b, e = bias
    return math.sqrt((statistical or 0.0) ** 2 + b ** 2 + e ** 2)


def accuracy(scene, cal):
    """The ``accuracy`` entry of a drum's comparison.json: θ_dyn (deg) and Γ0 (1/s) with
    their statistical error, the knobs' bias and the total; or the reason there is none."""
    kb = knob_bias(scene)
    if kb is None:
        return dict(available=False, reason="no knob bias measured for this scene and these "
                    "engine knobs (avalanche bench dem --parts knobs measures the bundled drum)")
    th, th_stat = cal["theta_dyn"]["value"], cal["theta_dyn"].get("uncertainty") or 0.0
    g0, g0_stat = cal["gamma0"]["value"], cal["gamma0"].get("uncertainty") or 0.0
    g0_bias = (kb["gamma0"][0] * g0, kb["gamma0"][1] * g0)
    return dict(available=True, source=kb["source"], setting=kb["setting"],
                rule="sqrt(statistical^2 + bias^2 + bias_error^2)",
                theta_dyn=dict(value=th, statistical=th_stat, bias=kb["theta_dyn"][0],
                               bias_error=kb["theta_dyn"][1],
                               total=total_error(th_stat, kb["theta_dyn"]), unit="deg"),
                gamma0=dict(value=g0, statistical=g0_stat, bias=g0_bias[0],
                            bias_error=g0_bias[1], total=total_error(g0_stat, g0_bias),
                            unit="1/s"))
