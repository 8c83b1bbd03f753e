"""Reading problem files: the bounded TOML reader, the loader that dispatches to a family,
and the bundled problems."""
