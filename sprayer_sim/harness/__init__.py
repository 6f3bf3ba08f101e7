"""Node graphs in one process on simulated time: the harness and the flow and boom graphs."""
