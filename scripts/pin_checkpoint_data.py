"""Pin the data of a training checkpoint: ``python scripts/pin_checkpoint_data.py CKPT DATA``.

Issue 27: control-s1 started when ``training.train``'s default data was ``../shared/data`` alone and saved
``data: ""`` (the default). The default is now ``../shared/data + ../shared/data-long``, so a resume would
read other data; this rewrites the checkpoint's ``train_config.data`` to DATA (``../shared/data``), the data
it trained on, so ``--resume`` continues on the same pieces. Nothing else changes."""
import sys

import torch

path, value = sys.argv[1], sys.argv[2]
ck = torch.load(path, map_location="cpu", weights_only=True)
old = ck["train_config"].get("data")
ck["train_config"]["data"] = value
torch.save(ck, path)
print(f"{path}: train_config.data {old!r} -> {value!r}")
