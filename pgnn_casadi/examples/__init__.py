"""Shipped examples, copied out of the installed package by ``pgnn-fit example NAME DIR``.

``paper_rig``: the virtual-rig identification campaign of ``identification/paper_rig/`` (ten valve
steps from rest and a blocked-piston test, with ``job.toml`` and ``job_steps.toml``). In a checkout
the directory is a link to ``identification/paper_rig``; an installed wheel carries a copy.
"""
