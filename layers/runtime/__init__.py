"""Processes: running one node, launching the whole system, recording and replaying it."""
