"""Pure mathematics: quaternions (scalar-last), sphere geometry, graphs, convex obstacles,
conflict tests, the consensus protocol and the Q-CAC cones. Imports only ``trajopt.core``."""
