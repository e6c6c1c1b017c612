"""Small pieces shared by every package (no Drake, no torch)."""
