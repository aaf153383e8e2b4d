#!/usr/bin/env python3
"""Export a DUSt3R checkpoint you obtained to a ``pointmap/1`` ONNX file (see models/README.md).

Same as ``edgeagent model export-dust3r``; needs torch, onnx and the upstream classes (mini-dust3r):

    python models/export_dust3r.py DUSt3R_ViTLarge_BaseDecoder_512_dpt.pth -o models/dust3r_512_dpt.onnx
    python models/export_dust3r.py path/to/hf_folder -o models/dust3r_512_dpt_fp16.onnx --fp16
"""

from __future__ import annotations

import sys

from edgeagent.cli import main

if __name__ == "__main__":
    sys.exit(main(["model", "export-dust3r", *sys.argv[1:]]))
