"""Offline analysis of flight logs and plans: STL verdict, metrics, report, plots."""
