"""Recorded RGB-D episodes in the ROS 2 ecosystem's format: rosbag2 in MCAP, standard message types.

:mod:`~dualmanip.bag.topics` names the topics, :mod:`~dualmanip.bag.writer` writes a bag (``dualmanip
record``), :mod:`~dualmanip.bag.reader` reads one — this project's or another writer's, RealSense-style
names and 16-bit millimetre depth included — as the observations a method sees (``dualmanip replay``).
Reading and writing are `rosbags <https://gitlab.com/ternaris/rosbags>`_' (pure Python; no ROS needed).
"""
