"""Campaigns: a matrix of closed-loop lock-step runs over CAN, on Dask distributed, judged by oracles.

A campaign file (TOML) names a base scenario, the axes of its matrix (laws, gains, roads, speeds,
vehicles, seeds, faults: any scenario key) and the pass/fail oracles of each run
(``tire_deflection_rms_front < 0.007``). :func:`load` reads and checks all of it before anything
runs; :func:`run_campaign` runs what is not done yet on an embedded LocalCluster, a real Dask
cluster or one by one, and writes one table, a JSON file and a plot of the oracles::

    from hil_suspension.campaign import load, run_campaign

    result = run_campaign(load("campaign.toml"), "out/campaign", workers=2)
    result["summary"]["fail"], result["files"]["table"]

``hil campaign FILE.toml`` is the command line of the same.
"""

from __future__ import annotations

from .execute import run_campaign
from .oracle import CampaignError, Oracle, known_metrics, parse_oracle
from .spec import Campaign, Run, from_dict, load, scenario_hash

__all__ = ["Campaign", "CampaignError", "Oracle", "Run", "from_dict", "known_metrics", "load", "parse_oracle",
           "run_campaign", "scenario_hash"]
