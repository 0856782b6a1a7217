# Merge category "behind": one car reaches the merge point (target-lane s = 200 m) after ~3.8 s,
# inside the CAV's conflict window: the CAV must slow down or stop and merge behind it.
name: merge_behind
description: "One car arriving in the conflict window: merge behind it"
map: {builtin: occluded_yield_junction, params: {}}
t_now: 0.0
p_rel: 0.98
external: {connected: true, timestamp: 0.0}
ego: {s: 135.0, v: 4.2, a: 0.0}
objects:
  - {id: car1, source: external, lane: target, s: 170.0, v: 8.0, timestamp: 0.0,
     sigma_pos: 0.5, sigma_v: 0.5, length: 4.5}
