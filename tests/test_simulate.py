"""The simulate study's outputs (studies/simulate.py): the CAV's trajectory per episode as CSV,
read back against the episode's own arrays."""

from __future__ import annotations

import numpy as np

from cavplan.sim.episode import run_episode
from cavplan.sim.scenario import parse_scenario
from cavplan.studies.simulate import TRAJECTORY_COLUMNS, write_trajectories


def test_the_trajectory_csv_is_the_episodes_state(tmp_path):
    ep = run_episode(parse_scenario("no_traffic:duration=4"), 3, record_frames=False)
    out = write_trajectories(tmp_path / "traj", [ep])
    path = out / "no_traffic-3.csv"
    assert path.read_text().splitlines()[0] == ",".join(TRAJECTORY_COLUMNS)
    table = np.loadtxt(path, delimiter=",", skiprows=1)
    want = np.column_stack([ep.t, ep.state[:, :6], ep.s, ep.d])
    assert table.shape == want.shape == (ep.t.size, len(TRAJECTORY_COLUMNS))
    np.testing.assert_allclose(table, want, rtol=1e-5, atol=1e-5)  # (6 significant digits)
