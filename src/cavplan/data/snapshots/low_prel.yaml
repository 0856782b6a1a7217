# Like merge_empty, but the external source is unreliable (p_rel below p_rel_min = 0.95): the
# planner falls back to its own sensors, which cannot see past the house, and must creep/stop.
name: low_prel
description: "Empty main road but unreliable external perception: ego sensors only"
map: {builtin: occluded_yield_junction, params: {}}
t_now: 0.0
p_rel: 0.6
external: {connected: true, timestamp: 0.0}
ego: {s: 135.0, v: 4.2, a: 0.0}
objects: []
