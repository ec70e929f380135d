"""Shared plumbing of the dmdsm graph: PointCloud2 to numpy structured arrays, QoS profiles,
diagnostics counters, parameter descriptors and the multi-process test harness.
"""
