# Merge category "gap": two cars on the target lane with a wide gap; car1 passes the merge point
# (target-lane s = 200 m) after ~1.3 s, car2 (at the edge of the infrastructure field of view,
# 85 m upstream, and slower than the limit) after ~13 s. The CAV merges into the gap.
# Adjusted from ego s = 135, car1 s = 185, car2 s = 110 at 8 m/s, for which the planner chose
# gentle_stop (no merge candidate with p_risk <= 0.05).
name: merge_gap
description: "Two cars with a wide gap on the target lane: merge into the gap"
map: {builtin: occluded_yield_junction, params: {}}
t_now: 0.0
p_rel: 0.98
external: {connected: true, timestamp: 0.0}
ego: {s: 140.0, v: 4.2, a: 0.0}
objects:
  - {id: car1, source: external, lane: target, s: 190.0, v: 8.0, timestamp: 0.0,
     sigma_pos: 0.5, sigma_v: 0.5, length: 4.5}
  - {id: car2, source: external, lane: target, s: 115.0, v: 6.5, timestamp: 0.0,
     sigma_pos: 0.5, sigma_v: 0.5, length: 4.5}
