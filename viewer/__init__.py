"""Seeing trunkplan: the interactive viser viewer, static matplotlib pictures, solution-space sampling.

GUI code lives here, never in :mod:`planner`. :mod:`.geometry` turns postures and scenes into
arrays both front ends draw; :mod:`.operator` is the paper's operator mode (tip, links and
redundancy steering a posture through the closed-form IK); :mod:`.solution_space` samples
(r1, θ1, θ2) with the planner's validity function; :mod:`.render` (matplotlib, Agg) and
:mod:`.viewer` (viser) draw them. Import the front ends lazily: they pull in heavy packages.
"""
