"""``python -m navscore_ros.core.data.scenarionet FILE_OR_DIR... --out DIR [--stride S]`` (see :func:`main`)."""

from navscore_ros.core.data.scenarionet.importer import main

if __name__ == "__main__":
    raise SystemExit(main())
