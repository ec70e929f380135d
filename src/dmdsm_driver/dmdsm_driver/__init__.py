"""DMDSM sensor driver: serial wire protocol, pyserial driver node, physics-grounded sensor
simulator and virtual serial device, rosbag2 MCAP recorder and player.
"""
