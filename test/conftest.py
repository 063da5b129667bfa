"""Test session setup: an isolated ROS 2 domain with localhost-only discovery, and SIGINT not ignored.

Every test that starts ROS processes inherits these variables, so two test sessions on one
machine never see each other's graphs.
"""
import os
import signal

# Fixed per session (derived from the pid) and inside the safe range 1..100.
os.environ["ROS_DOMAIN_ID"] = os.environ.get("HFC_TEST_DOMAIN_ID", str(os.getpid() % 100 + 1))
os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
os.environ.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")

# A session started in the background of a non-interactive shell (`pytest &`) has SIGINT
# ignored, and every process it starts would inherit that: `hfc run` would then ignore the
# tests' SIGINT. A handler of this process's own is reset to the default in each child.
if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
    signal.signal(signal.SIGINT, signal.default_int_handler)
