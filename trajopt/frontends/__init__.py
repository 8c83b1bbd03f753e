"""Steps that run before a planner: goal assignment and the OMPL sampling front end."""
