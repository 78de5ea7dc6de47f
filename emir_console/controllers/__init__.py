"""The formation controller family, one module per concern.

``types`` (shared vocabulary), ``thesis`` (the thesis's algorithm), ``default``
(the estimated-pose controller), ``estimation`` (the leader-pose filter),
``odometry`` (both robots' reported motion), ``reversing`` (the backing-up
law), ``guard`` (the raw-reading safety veto under every controller) and
``governor`` (the leader's command shaped to the formation's envelope).
Pure: no I/O, no threads, no clock reads. :mod:`emir_console.formation` is
the public face.
"""
