"""cavplan: motion planning for connected automated vehicles at occluded intersections.

Implements the combined behaviour and longitudinal planning of Müller et al., "Motion Planning for
Connected Automated Vehicles at Occluded Intersections With Infrastructure Sensors" (the seed
paper): situation contexts, behaviour options, the analytic time-weighted-jerk OCP, set-based
safety (stop set, PNR, PGA, fail-safe) and the probabilistic risk model, explored by Algorithm 1.

Units: SI throughout — metres, seconds, m/s, m/s², m/s³, radians, 1/m for curvature. Positions
along a path are arc lengths ``s`` [m]; lateral offsets ``d`` [m] are positive to the left.
"""

__version__ = "0.1.0"
