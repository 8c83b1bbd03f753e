"""The solver-agnostic problem description (``problem``), the result of a solve (``result``),
distances to a problem's obstacles, vehicle dynamics and the communication network."""
