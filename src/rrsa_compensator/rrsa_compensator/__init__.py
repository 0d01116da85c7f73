"""Kollmorgen PID, bench compensators and RRSA control strategies."""
