"""Simulation of the G1: PD actuation (`sim.actuation`), scenes with terrain and objects
(`sim.scene`, `sim.terrain`) and a batched CPU backend (`sim.cpu_backend`). See docs/sim.md."""
