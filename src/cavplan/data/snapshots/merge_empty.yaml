# Merge category "empty": no road user on the target lane; the infrastructure sensor is
# connected and reliable, so the CAV can merge without stopping.
name: merge_empty
description: "Empty main road, reliable external perception: merge without stopping"
map: {builtin: occluded_yield_junction, params: {}}
t_now: 0.0          # [s]
p_rel: 0.98         # reliability of the external source
external: {connected: true, timestamp: 0.0}
ego: {s: 135.0, v: 4.2, a: 0.0}   # ego route s [m] (yield line at 149.27), v [m/s], a [m/s^2]
objects: []
