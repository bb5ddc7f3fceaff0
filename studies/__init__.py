"""The lab: scenarios, the closed-loop harness that flies the real ground station, metrics, plots, energy
fronts, PSO tuning, benchmarks, fuzzers and the fault proxy. It may import every room; nothing in the product
imports it.
"""
