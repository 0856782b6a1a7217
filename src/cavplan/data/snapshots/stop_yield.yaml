# Stop and yield: a dense platoon of three cars (15 m spacing at 8 m/s, ~1.9 s headway) passes
# the merge point (target-lane s = 200 m) between ~2.5 s and ~6.3 s: no gap, the CAV yields.
name: stop_yield
description: "Dense platoon on the target lane: stop at the yield line"
map: {builtin: occluded_yield_junction, params: {}}
t_now: 0.0
p_rel: 0.98
external: {connected: true, timestamp: 0.0}
ego: {s: 140.0, v: 4.2, a: 0.0}
objects:
  - {id: car1, source: external, lane: target, s: 180.0, v: 8.0, timestamp: 0.0,
     sigma_pos: 0.5, sigma_v: 0.5, length: 4.5}
  - {id: car2, source: external, lane: target, s: 165.0, v: 8.0, timestamp: 0.0,
     sigma_pos: 0.5, sigma_v: 0.5, length: 4.5}
  - {id: car3, source: external, lane: target, s: 150.0, v: 8.0, timestamp: 0.0,
     sigma_pos: 0.5, sigma_v: 0.5, length: 4.5}
