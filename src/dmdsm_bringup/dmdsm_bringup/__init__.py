"""The dmdsm command line (simulate, process, run, record, play, train, plot), the offline pipeline
and the live graph runner with default parameter files.
"""
