"""Time as integer nanoseconds, the way ROS stamps carry it, and its one conversion to seconds."""


def ns_to_s(t_ns: int) -> float:
    """Seconds from integer nanoseconds; every node and the offline engine convert stamps with this."""
    return t_ns / 1e9


def stamp_to_ns(sec: int, nanosec: int) -> int:
    """Integer nanoseconds from a builtin_interfaces/Time's fields."""
    return sec * 1_000_000_000 + nanosec
