"""Infrastructure every layer may use: errors, unit tables, input limits, the deadline and
progress reporting. Imports nothing else of trajopt."""
