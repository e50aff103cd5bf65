"""The robots' behaviour trees (py_trees) and the leaves, guards and features they are built
from: :mod:`.youbot1`, :mod:`.youbot2`; :mod:`.core` (context, phases, recoveries),
:mod:`.leaves`, :mod:`.guards`, :mod:`.features`."""
