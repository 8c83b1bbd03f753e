"""Safety layers that keep a step collision-free on its whole segment: positions
(centralised QP), local (per vehicle) and the sphere family's great-circle layer."""
