"""The tooling around the system: the ``handover`` command (``cli``), the launcher of ``handover
up`` and its process table, the embedded router and its access control, ``handover record``,
the compose generator and the profiling hook. What every process agrees on (keys, messages,
codec, robot description, the link protocol) is the contract in :mod:`protocol`."""
