"""Rig I/O: signal files in and out (CSV tables, MTS RPC III time histories, drive files)."""
