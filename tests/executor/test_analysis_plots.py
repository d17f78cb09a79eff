"""robustness.png shows every sub-specification category (a failing home hold too), weighted
curves on their own axis; scene.png's markers are in its legend."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from executor.analysis.analysis import analyze_plan
from executor.analysis.report import robustness_profiles, write_plots
from planning.specs import CATEGORIES


def test_robustness_profiles_cover_every_category(turbine_plan) -> None:
    a = analyze_plan(turbine_plan, "plan.mcap")
    times, profiles = robustness_profiles(a)
    present = {c for c in CATEGORIES if any(s.name.startswith(f"{c}.") or s.name == c
                                            for s in a.specs)}
    assert "hm" in present and present <= set(profiles), (present, sorted(profiles))
    for name, rho in profiles.items():
        assert len(rho) == len(times) and np.all(np.isfinite(rho)), name
    if turbine_plan.mission.weights is not None:
        assert any(k.endswith(" (weighted)") for k in profiles)


def test_figures_are_written_with_the_new_axes(tmp_path: Path, turbine_plan) -> None:
    import matplotlib.pyplot as plt

    from executor.analysis import plots

    a = analyze_plan(turbine_plan, "plan.mcap")
    captured = {}
    real_save = plots._save

    def save(fig, path):
        captured[Path(path).name] = [(ax.get_ylabel(), [t.get_text() for t in
                                      (ax.get_legend().get_texts() if ax.get_legend() else [])])
                                     for ax in fig.axes]
        return real_save(fig, path)

    plots._save = save
    try:
        written = write_plots(a, tmp_path)
    finally:
        plots._save = real_save
        plt.close("all")
    assert (tmp_path / "robustness.png") in written
    axes = captured["robustness.png"]
    assert axes[0][0] == "robustness [m]" and any("hm" in t for t in axes[0][1])
    if turbine_plan.mission.weights is not None:
        assert len(axes) == 2 and "weighted" in axes[1][0]
        assert all("(weighted)" in t for t in axes[1][1])
    scene = captured["scene.png"][0][1]
    assert "home" in scene and "target area" in scene and "obstacle" in scene
