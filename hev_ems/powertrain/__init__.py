"""The powertrain: vehicle configuration, driving cycles, per-step maps and the exact plant."""
