"""Imported, last of its preload, by the process that the local cluster's workers are forked from
(:func:`workflow.run.executors.start_worker_server`), and by nothing else.

That process holds nothing to release, so when its parent ends it ends at once, instead of tearing
down an interpreter with every preloaded module (0.8 s of CPU after each run, during which a pipe on
the command's output stays open). The workers forked from it end by ``os._exit`` already.
"""

import atexit
import os

atexit.register(os._exit, 0)  # registered last, run first
