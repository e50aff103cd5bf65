import os
import sys

from .cli import main
from .profiling import ENV_VAR, profiled

if os.environ.get(ENV_VAR):
    raise SystemExit(profiled(main, os.environ[ENV_VAR], sys.argv[1:]))
raise SystemExit(main())
