"""edgeagent model: check pointmap models against pointmap/1, export DUSt3R checkpoints to it."""

from __future__ import annotations

import argparse

from edgeagent.commands._common import add_json, print_json, say

HELP = "check a pointmap model (file or server) against the pointmap/1 contract; export a DUSt3R checkpoint; write a Triton repository"


def configure(p: argparse.ArgumentParser) -> None:
    sub = p.add_subparsers(dest="model_command", metavar="SUBCOMMAND", required=True)
    c = sub.add_parser("check", help="validate a model and time one inference")
    c.add_argument("model", metavar="MODEL.onnx|URL",
                   help="a pointmap/1 file, or a model on a Triton / KServe v2 server (grpc://HOST:8001/MODEL, http://HOST:8000/MODEL)")
    c.add_argument(
        "--providers",
        default=None,
        help="comma-separated ONNX Runtime providers in order of preference (default: TensorRT, CUDA, CPU)",
    )
    c.add_argument("--threads", type=int, default=0, help="intra-op threads (0 = ONNX Runtime's default)")
    c.add_argument("--runs", type=int, default=1, help="inferences to time (the fastest is reported)")
    add_json(c)
    t = sub.add_parser("triton-repo", help="write a Triton model repository (onnxruntime backend) for a pointmap/1 file")
    t.add_argument("model", metavar="MODEL.onnx")
    t.add_argument("--out", required=True, metavar="REPO", help="the model repository folder (tritonserver --model-repository)")
    t.add_argument("--name", default="pointmap", help="the model's name on the server (default pointmap)")
    t.add_argument("--max-batch", type=int, default=8,
                   help="Triton's max_batch_size with dynamic batching across cameras (0: none, the file as it is)")
    t.add_argument("--fp16", action="store_true", help="TensorRT execution accelerator in fp16 (implies --tensorrt)")
    t.add_argument("--tensorrt", action="store_true", help="TensorRT execution accelerator (GPU) in fp32")
    t.add_argument("--instances", type=int, default=1, help="model instances (instance_group count)")
    add_json(t)
    e = sub.add_parser(
        "export-dust3r",
        help="DUSt3R checkpoint (.pth or Hugging Face folder) -> pointmap/1 ONNX (needs torch + mini-dust3r)",
    )
    e.add_argument(
        "checkpoint",
        metavar="CHECKPOINT",
        help="a .pth file holding args.model, or a folder with config.json + model.safetensors",
    )
    e.add_argument("-o", "--output", required=True, metavar="OUT.onnx")
    e.add_argument(
        "--height",
        type=int,
        default=None,
        help="network input height in px (default 384; 224 for 224 models)",
    )
    e.add_argument(
        "--width", type=int, default=None, help="network input width in px (default 512; 224 for 224 models)"
    )
    e.add_argument(
        "--fp16", action="store_true", help="encoder and decoder in fp16, heads and post-processing fp32"
    )
    e.add_argument("--opset", type=int, default=17, help="ONNX opset (>= 17)")
    e.add_argument("--no-enc-feat", action="store_true", help="leave out the enc_feat_1/enc_feat_2 outputs")
    e.add_argument(
        "--split",
        action="store_true",
        help="write OUT as a folder with encoder.onnx + decoder.onnx (survey encodings cached per camera); "
        "point pointmap.model at OUT/decoder.onnx",
    )
    e.add_argument(
        "--license", default=None, help="licence string stored in the metadata (default: CC BY-NC-SA 4.0)"
    )
    add_json(e)


def main(args: argparse.Namespace) -> int:
    if args.model_command == "check":
        from edgeagent.pointmap.check import check_model
        from edgeagent.pointmap.onnx_model import DEFAULT_PROVIDERS

        providers = (
            tuple(p.strip() for p in args.providers.split(",") if p.strip())
            if args.providers
            else DEFAULT_PROVIDERS
        )
        report = check_model(args.model, providers=providers, intra_op_threads=args.threads, runs=args.runs)
        if args.json:
            print_json(report)
        else:
            say(f"{report['file']}: {report['contract']} ok")
            say(
                f"  family {report['family']}, {report['width']}x{report['height']} px, patch {report['patch_size']}, "
                + (f"server, max batch {report['max_batch_size']}" if report.get("server") else f"{report['bytes'] / 1e6:.1f} MB")
            )
            say(f"  checkpoint {report['checkpoint']}, licence {report['license']}")
            say(f"  providers {', '.join(report['providers'])}")
            say(f"  outputs {', '.join(report['outputs'])}")
            say(
                f"  load {report['load_s']:.2f} s, {report['time_per_pair_s']:.3f} s per pair (synthetic pair, {report['runs']} run(s))"
            )
            if report["split"]:
                say(
                    f"  split model: {report['time_per_pair_cached_survey_s']:.3f} s per pair with the survey encoding cached"
                )
        return 0
    if args.model_command == "triton-repo":
        from edgeagent.pointmap.triton_repo import write_triton_repo

        report = write_triton_repo(args.model, args.out, name=args.name, max_batch=args.max_batch, fp16=args.fp16,
                                   tensorrt=args.tensorrt, instances=args.instances)
        if args.json:
            print_json(report)
        else:
            say(f"wrote {report['config']} and {report['onnx']} (max batch {report['max_batch_size']}, "
                f"{report['instances']} instance(s){', TensorRT ' + ('fp16' if report['fp16'] else 'fp32') if report['tensorrt'] else ''})")
            say(f"serve it: tritonserver --model-repository {report['repository']}; "
                f"then pointmap.model = \"grpc://HOST:8001/{report['model']}\"")
        return 0
    if args.model_command == "export-dust3r":
        from edgeagent.pointmap.export import export_checkpoint

        report = export_checkpoint(
            args.checkpoint,
            args.output,
            height=args.height,
            width=args.width,
            fp16=args.fp16,
            opset=args.opset,
            enc_feat=not args.no_enc_feat,
            license=args.license,
            split=args.split,
        )
        if args.json:
            print_json(report)
        elif args.split:
            say(f"wrote {report['encoder']['onnx']} and {report['decoder']['onnx']}")
        else:
            say(
                f"wrote {report['onnx']} ({report['bytes'] / 1e6:.1f} MB{', external data ' + report['external_data'] if report['external_data'] else ''})"
            )
        return 0
    raise AssertionError(args.model_command)
