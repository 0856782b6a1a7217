# Merge category "before": one car far upstream on the target lane (merge point at target-lane
# s = 200 m, i.e. 75 m away at 8 m/s ~ 9.4 s), so the CAV can merge in front of it.
# The ego starts at s = 143 m (not 140 m): from 140 m the planner found no merge candidate with
# p_risk <= 0.05 for this car (it chose gentle_stop), from 143 m it merges before the car.
name: merge_before
description: "One car far upstream on the target lane: merge before it"
map: {builtin: occluded_yield_junction, params: {}}
t_now: 0.0
p_rel: 0.98
external: {connected: true, timestamp: 0.0}
ego: {s: 143.0, v: 4.2, a: 0.0}
objects:
  - {id: car1, source: external, lane: target, s: 125.0, v: 8.0, timestamp: 0.0,
     sigma_pos: 0.5, sigma_v: 0.5, length: 4.5}
