"""Browser viewer of a run directory: ``python apps/viewer.py OUT [--data DIR] [--host H] [--port P]``.

The same as ``d2gslam view OUT ...`` (see ``d2gslam_warp/view/server.py`` for what it shows);
it serves on 127.0.0.1:8080 by default and runs until Ctrl-C.
"""

import sys

from d2gslam_warp.cli import main

if __name__ == "__main__":
    sys.exit(main(["view", *sys.argv[1:]]))
