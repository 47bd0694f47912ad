"""``ego3rt export``: a checkpoint's network for one static input shape, as ONNX or a torch.export program."""

from __future__ import annotations

import argparse

from ego3rt.commands.arguments import positive_int

HELP = "export a checkpoint's network (images + cameras -> head tensors) to ONNX or torch.export for a static shape"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--checkpoint", required=True, metavar="CKPT", help="checkpoint or run directory of `ego3rt train`")
    parser.add_argument("--format", required=True, choices=("onnx", "torch-export"), help="onnx (opset 18) or torch-export (.pt2)")
    parser.add_argument("--out", required=True, metavar="FILE", help="file to write (.onnx or .pt2)")
    parser.add_argument("--cameras", type=positive_int, default=None, metavar="N", help="camera slots (default: the checkpoint's data.cameras)")
    parser.add_argument("--image-size", type=positive_int, nargs=2, default=None, metavar=("W", "H"),
                        help="network input size, multiples of 32 (default: the padded data.resize_hw, when set)")
    parser.add_argument("--no-check", action="store_true", help="skip running the export against eager PyTorch")


def run(args: argparse.Namespace) -> int:
    import torch

    from ego3rt.errors import UserError
    from ego3rt.eval.model_io import load_trained_model
    from ego3rt.inference.export import check_shape, default_image_size, export_onnx, export_program, run_onnx
    from ego3rt.outputs import check_output_file

    out = check_output_file(args.out, "--out")
    model, cfg, _ = load_trained_model(args.checkpoint, None, torch.device("cpu"))
    model = model.to(memory_format=torch.contiguous_format)
    cameras = args.cameras or len(cfg.data.cameras)
    size = tuple(args.image_size) if args.image_size else default_image_size(cfg)
    if size is None:
        raise UserError("--image-size: required (the checkpoint's data section resizes by a scale, not to a size): W H, multiples of 32")
    check_shape(cfg, cameras, size)
    program, wrapper, inputs = export_program(model, cfg, cameras, size)
    if args.format == "torch-export":
        # core ATen ops: this also inlines the fp32 autocast regions, which torch.export.load cannot read back
        program = program.run_decompositions()
        torch.export.save(program, str(out))
        run_export = lambda: program.module()(*inputs)  # noqa: E731
    else:
        export_onnx(program, wrapper, out)
        run_export = None
        try:
            import onnxruntime  # noqa: F401
        except ImportError:
            args.no_check = True
        else:
            run_export = lambda: run_onnx(out, inputs)  # noqa: E731
    heads = "6 task groups x (heatmap, reg, height, dim, rot, vel)" if model.det_head is not None else "no detection head"
    print(f"exported: {out} ({args.format}, {cameras} cameras at {size[0]}x{size[1]}; {len(wrapper.output_names)} outputs: "
          f"{heads}{', seg' if model.seg_head is not None else ''})")
    if not args.no_check and run_export is not None:
        with torch.no_grad():
            reference = wrapper(*inputs)
            got = run_export()
        diff = max(float((torch.as_tensor(g) - r).abs().max()) for g, r in zip(got, reference))
        print(f"check: max |export - eager| = {diff:.2e} over all outputs on random images")
    return 0
