"""Running the node graph as separate processes: supervisor, ``ssins graph`` runner, bag read-back.

* :mod:`.supervisor` - start/poll/stop node processes, CPU time from /proc;
* :mod:`.runner` - :func:`run_graph`, the code path of ``ssins graph``;
* :mod:`.bagread` - read a recorded bag back (rosbags), errors for the plot;
* :mod:`.standin` - a stand-in for the graph nodes implementing the flow contract.
"""
