"""Every test runs offline: nothing is fetched from a model or data hub (the Hub-loading code
is tested from local folders and caches). Set before any test imports ``datasets`` or
``huggingface_hub``, which read these once."""

import os

os.environ["HF_DATASETS_OFFLINE"] = "1"
os.environ["HF_HUB_OFFLINE"] = "1"
