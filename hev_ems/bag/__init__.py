"""MCAP bags: recording, reading, replay (the only home of mcap)."""
