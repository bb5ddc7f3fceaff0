"""Flight campaigns: many flights of the real ground station, drawn from a distribution, on a process pool or Ray.

* :mod:`.spec`: the campaign spec (a TOML file) and its validation (errors name the field).
* :mod:`.missions`: one flight's parameters drawn from (master seed, flight index) (:class:`FlightPlan`).
* :mod:`.flight`: a plan flown by :class:`gcs.station.Station` in lockstep with the plant, its figures,
  and the MCAP log of a failed flight.
* :mod:`.engine`: the local process pool and Ray, resumable (a JSONL per flight), retry once on a crash.
* :mod:`.report`: Wilson intervals, per-controller tables, report.md and the PNGs.
* :mod:`.cli`: ``blimp campaign``.
"""
