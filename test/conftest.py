"""Test session setup: an isolated ROS 2 domain with localhost-only discovery.

Every test that starts ROS processes inherits these variables, so two test sessions on one
machine never see each other's graphs.
"""
import os

# Fixed per session (derived from the pid) and inside the safe range 1..100.
os.environ["ROS_DOMAIN_ID"] = os.environ.get("HFC_TEST_DOMAIN_ID", str(os.getpid() % 100 + 1))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
