"""Monitoring in flight: deviation and forecast triggers, replanning and reassignment
requests to :mod:`planning.replan`, task service."""
