//! Integration tests across nodes live in tests/.
