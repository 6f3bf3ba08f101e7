"""Node graphs in one process on simulated time: the harness, the flow and boom graphs, their
bags, the replay of a bag through a controller and the Foxglove layout."""
