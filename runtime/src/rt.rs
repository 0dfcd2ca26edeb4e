//! Real-time settings of the daemon's threads (issue 9): SCHED_FIFO, affinity, mlockall.
