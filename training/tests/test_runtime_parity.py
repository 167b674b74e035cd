"""The runtime (mmgcn forward, on the CPU fallback adapter and on the CPU reference) gives the
same logits as this PyTorch definition on the same weights."""

import tempfile
import unittest
from pathlib import Path

import numpy as np
import torch
from safetensors.torch import load_file, save_file

from common import mmgcn
from export import convert
from tfgcn import TFGCN, Widths


def randomised(widths, seed):
    """A model whose BN statistics, PA and alpha are not their initial values, so eval-mode
    BN and the learned adjacency are really exercised."""
    torch.manual_seed(seed)
    m = TFGCN(widths)
    with torch.no_grad():
        for name, p in m.named_parameters():
            if name.endswith("PA") or name.endswith("alpha"):
                p.add_(torch.randn_like(p) * 0.1)
            elif ".bn." in name or "conv.1." in name or name.startswith("data_bn"):
                p.copy_(torch.rand_like(p) + 0.5 if name.endswith("weight") else torch.randn_like(p) * 0.1)
        m.train()
        for _ in range(3):  # running statistics from data, as training leaves them
            m(torch.randn(4, 3, 40, 26, 1) * 300 + 500)
    return m.eval()


class RuntimeParity(unittest.TestCase):
    def test_forward_matches(self):
        m = randomised(Widths.parse("8,16,32/32,48,64/64"), 11)
        g = torch.Generator().manual_seed(5)
        motion = torch.randn(2, 3, 37, 26, 1, generator=g) * 300 + 500
        motion[:, :, :, 20:] = 0  # absent objects
        with torch.no_grad():
            ref = m.double()(motion.double())
        with tempfile.TemporaryDirectory() as d:
            d = Path(d)
            torch.save(m.float().state_dict(), d / "ckpt.pt")
            convert(d / "ckpt.pt", d / "w.safetensors")
            save_file({"motion": motion.contiguous()}, str(d / "in.safetensors"))
            for device in ("fallback", "cpu"):
                out = d / f"out_{device}.safetensors"
                mmgcn("forward", "--weights", d / "w.safetensors", "--input", d / "in.safetensors",
                      "--output", out, "--device", device)
                got = load_file(str(out))["logits"].double()
                self.assertEqual(tuple(got.shape), (2, 14, 37))
                err = (got - ref).abs().max().item()
                scale = ref.abs().max().item()
                # float32 through ~40 layers: the golden tests see ~1e-5 relative.
                self.assertLess(err, 1e-4 * scale, f"{device}: max abs {err} at scale {scale}")
                self.assertTrue(np.array_equal(got.argmax(1).numpy(), ref.argmax(1).numpy())
                                or err < 1e-5 * scale)


if __name__ == "__main__":
    unittest.main()
