"""Command line of the envs package: ``python -m envs collect|coverage|motion|info ...``.

    python -m envs collect BlockS data/blocks          # appendix Table 4 size, resumable
    python -m envs coverage data/blocks
    python -m envs motion data/button                  # Metaworld datasets
    python -m envs info data/blocks
"""

from envs.dataset import main

if __name__ == "__main__":
    raise SystemExit(main())
