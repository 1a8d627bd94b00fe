"""Fault plans and their runner (launch --faults), and the layers inject command."""
