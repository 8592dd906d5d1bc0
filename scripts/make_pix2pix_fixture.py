"""Writes tests/fixtures/pix2pix/: a tiny generator in the reference PyTorch pix2pix's
layout (junyanz/pytorch-CycleGAN-and-pix2pix `UnetGenerator`, BatchNorm, dropout), saved
as `torch.save(net.state_dict())`, with an input and the generator's output in eval mode,
so that `toolchain import pix2pix` can be checked against PyTorch without PyTorch.

    python3 scripts/make_pix2pix_fixture.py   # needs torch; run once, commit the output

The module tree is built to give the reference's state_dict keys exactly (nested
`UnetSkipConnectionBlock`s, each an `nn.Sequential` called `model`).
"""
import json
import pathlib
import struct

import torch
import torch.nn as nn

NGF, DEPTH, SIZE = 2, 6, 64
OUT = pathlib.Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "pix2pix"


class Block(nn.Module):
    """One U-Net level: `model` is the nn.Sequential the reference builds."""

    def __init__(self, outer, inner, input_nc=None, sub=None, outermost=False, innermost=False, dropout=False):
        super().__init__()
        self.outermost = outermost
        cin = outer if input_nc is None else input_nc
        down = nn.Conv2d(cin, inner, 4, 2, 1, bias=False)
        if outermost:
            layers = [down, sub, nn.ReLU(True), nn.ConvTranspose2d(2 * inner, outer, 4, 2, 1), nn.Tanh()]
        elif innermost:
            layers = [nn.LeakyReLU(0.2, True), down, nn.ReLU(True),
                      nn.ConvTranspose2d(inner, outer, 4, 2, 1, bias=False), nn.BatchNorm2d(outer)]
        else:
            layers = [nn.LeakyReLU(0.2, True), down, nn.BatchNorm2d(inner), sub, nn.ReLU(True),
                      nn.ConvTranspose2d(2 * inner, outer, 4, 2, 1, bias=False), nn.BatchNorm2d(outer)]
            if dropout:
                layers.append(nn.Dropout(0.5))
        self.model = nn.Sequential(*layers)

    def forward(self, x):
        y = self.model(x)
        return y if self.outermost else torch.cat([x, y], 1)


class Unet(nn.Module):
    def __init__(self, input_nc, output_nc, depth, ngf):
        super().__init__()
        b = Block(ngf * 8, ngf * 8, innermost=True)
        for _ in range(depth - 5):
            b = Block(ngf * 8, ngf * 8, sub=b, dropout=True)
        b = Block(ngf * 4, ngf * 8, sub=b)
        b = Block(ngf * 2, ngf * 4, sub=b)
        b = Block(ngf, ngf * 2, sub=b)
        self.model = Block(output_nc, ngf, input_nc=input_nc, sub=b, outermost=True)

    def forward(self, x):
        return self.model(x)


def main():
    torch.manual_seed(7)
    net = Unet(1, 1, DEPTH, NGF)
    # Weights as after training: nothing at its initial value, running statistics too.
    with torch.no_grad():
        for name, t in net.state_dict().items():
            if name.endswith("num_batches_tracked"):
                t.fill_(1234)
            elif name.endswith("running_var"):
                t.copy_(torch.rand_like(t) + 0.5)
            elif t.dtype.is_floating_point:
                t.copy_(torch.randn_like(t) * 0.3)
    net.eval()
    x = torch.rand(1, 1, SIZE, SIZE) * 2 - 1
    with torch.no_grad():
        y = net(x)
    OUT.mkdir(parents=True, exist_ok=True)
    torch.save(net.state_dict(), OUT / "netG.pth")
    for name, t in (("input", x), ("expected", y)):
        (OUT / f"{name}.f32").write_bytes(struct.pack(f"<{t.numel()}f", *t.flatten().tolist()))
    info = {"ngf": NGF, "depth": DEPTH, "size": SIZE, "input_nc": 1, "output_nc": 1,
            "torch": torch.__version__, "keys": len(net.state_dict()),
            "parameters": sum(p.numel() for p in net.parameters()),
            "expected_mean": float(y.mean())}
    (OUT / "fixture.json").write_text(json.dumps(info, indent=2) + "\n")
    # The reference's unet_256 size, for the Rust unit test of the parameter count.
    print("unet_256 ngf 64 parameters:", sum(p.numel() for p in Unet(3, 3, 8, 64).parameters()),
          "(1 channel:", sum(p.numel() for p in Unet(1, 1, 8, 64).parameters()), ")")
    print(info)


if __name__ == "__main__":
    main()
