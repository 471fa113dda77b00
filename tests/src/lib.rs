//! End-to-end tests across the dcbf crates live in `tests/`; this library is empty on purpose.
