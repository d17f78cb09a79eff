"""Onboard agents (docs/agents.md): ``executor agent`` flies one vehicle's trajectory on its
companion computer (:mod:`executor.agent.agent`, separation and ground-link policy in
:mod:`executor.agent.guard`), and the agent-mode ground station sends the trajectories and
splices (:mod:`executor.agent.ground`, :mod:`executor.agent.station`). Above ``flight/``,
``monitor/``, ``bus/`` and ``log/``, which it reuses; only the CLI imports it."""
