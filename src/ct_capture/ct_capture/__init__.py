"""Turntable (Dynamixel XM430) and RealSense D415 nodes, the Scan action recording ROS 2 bags, and a simulated rig."""
