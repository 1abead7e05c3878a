"""PyTorch twin of Rigel's train-step benchmark GPT (src/models/gpt_bench.rs), same architecture and
weight names: token + learned position embeddings, pre-LN blocks (causal self-attention, optionally a
pre-LN cross-attention to constant condition tokens), MLP ratio 4 with GELU(tanh), final LayerNorm, a
linear head, cross-entropy, AdamW (lr 1e-3, weight decay 0.01).

  python gpt_twin.py time gpt|gpt-cross THREADS REPEATS   median full-step ms (forward, loss, backward,
                                                            AdamW), then forward, backward, optimizer ms
  python gpt_twin.py fixture OUT.safetensors plain|cross    the parity fixture of the Rust test
      `models::gpt_bench::tests::twin_fixture_matches_pytorch`: seeded torch weights under Rigel's names,
      a batch (token ids as f32), and torch's loss before and after one AdamW step.
"""
import json
import struct
import sys
import time

import torch
import torch.nn as nn
import torch.nn.functional as F


class Attention(nn.Module):
    def __init__(self, width, heads, cross):
        super().__init__()
        self.heads, self.cross = heads, cross
        if cross:
            self.to_q = nn.Linear(width, width)
            self.to_kv = nn.Linear(width, 2 * width)
        else:
            self.to_qkv = nn.Linear(width, 3 * width)
        self.to_out = nn.Linear(width, width)

    def split(self, packed, k):
        # Rigel's layout: [B, L, k * C] -> k tensors [B, H, L, D].
        b, l, _ = packed.shape
        parts = packed.view(b, l, k, self.heads, -1)
        return [parts[:, :, i].transpose(1, 2) for i in range(k)]

    def forward(self, x, cond=None):
        if self.cross:
            (q,) = self.split(self.to_q(x), 1)
            k, v = self.split(self.to_kv(cond), 2)
        else:
            q, k, v = self.split(self.to_qkv(x), 3)
        out = F.scaled_dot_product_attention(q, k, v, is_causal=not self.cross)
        b, _, l, _ = out.shape
        return self.to_out(out.transpose(1, 2).reshape(b, l, -1))


class Block(nn.Module):
    def __init__(self, c, heads, mlp_ratio, cross, eps):
        super().__init__()
        self.ln_1 = nn.LayerNorm(c, eps=eps)
        self.attn = Attention(c, heads, cross=False)
        if cross:
            self.ln_cross = nn.LayerNorm(c, eps=eps)
            self.cross_attn = Attention(c, heads, cross=True)
        self.ln_2 = nn.LayerNorm(c, eps=eps)
        self.mlp = nn.Sequential(nn.Linear(c, mlp_ratio * c), nn.GELU(approximate="tanh"), nn.Linear(mlp_ratio * c, c))
        self.cross = cross

    def forward(self, x, cond):
        x = x + self.attn(self.ln_1(x))
        if self.cross:
            x = x + self.cross_attn(self.ln_cross(x), cond)
        return x + self.mlp(self.ln_2(x))


class Gpt(nn.Module):
    def __init__(self, cfg):
        super().__init__()
        c = cfg["width"]
        self.wte = nn.Embedding(cfg["vocab"], c)
        self.wpe = nn.Embedding(cfg["context"], c)
        cross = cfg["condition_tokens"] is not None
        self.blocks = nn.ModuleList(
            Block(c, cfg["heads"], cfg["mlp_ratio"], cross, cfg["ln_eps"]) for _ in range(cfg["layers"])
        )
        self.ln_f = nn.LayerNorm(c, eps=cfg["ln_eps"])
        self.head = nn.Linear(c, cfg["vocab"])

    def forward(self, tokens, cond):
        t = tokens.shape[1]
        x = self.wte(tokens) + self.wpe(torch.arange(t))
        for block in self.blocks:
            x = block(x, cond)
        return self.head(self.ln_f(x))


def config(name):
    cfg = dict(vocab=512, context=128, layers=4, width=256, heads=4, mlp_ratio=4, condition_tokens=None,
               batch=4, ln_eps=1e-5)
    if name == "gpt-cross":
        cfg["condition_tokens"] = 1024
    return cfg


def batch(cfg, gen):
    b, t = cfg["batch"], cfg["context"]
    seq = torch.randint(0, cfg["vocab"], (b, t + 1), generator=gen)
    m = cfg["condition_tokens"]
    cond = None if m is None else torch.randn(b, m, cfg["width"], generator=gen)
    return seq[:, :t], seq[:, 1:], cond


def loss_of(model, cfg, tokens, targets, cond):
    logits = model(tokens, cond)
    return F.cross_entropy(logits.reshape(-1, cfg["vocab"]), targets.reshape(-1))


def optimizer(model):
    return torch.optim.AdamW(model.parameters(), lr=1e-3, weight_decay=0.01)


def time_steps(name, threads, repeats):
    torch.set_num_threads(threads)
    torch.manual_seed(0)
    cfg = config(name)
    model, gen = Gpt(cfg), torch.Generator().manual_seed(1)
    opt = optimizer(model)
    tokens, targets, cond = batch(cfg, gen)
    phases = []
    for step in range(2 + repeats):
        s = time.perf_counter()
        loss = loss_of(model, cfg, tokens, targets, cond)
        f = time.perf_counter()
        loss.backward()
        b = time.perf_counter()
        opt.step()
        opt.zero_grad(set_to_none=True)
        o = time.perf_counter()
        if step >= 2:
            phases.append((o - s, f - s, b - f, o - b))
    mid = len(phases) // 2
    print(" ".join(f"{sorted(p[i] for p in phases)[mid] * 1e3:.3f}" for i in range(4)))


def write_safetensors(path, tensors, metadata):
    """The safetensors layout: header length, JSON header, little-endian F32 data."""
    header, data, offset = {"__metadata__": metadata}, b"", 0
    for name, t in tensors.items():
        raw = t.detach().contiguous().to(torch.float32).numpy().tobytes()
        header[name] = {"dtype": "F32", "shape": list(t.shape), "data_offsets": [offset, offset + len(raw)]}
        data += raw
        offset += len(raw)
    text = json.dumps(header).encode()
    text += b" " * (-len(text) % 8)
    with open(path, "wb") as f:
        f.write(struct.pack("<Q", len(text)) + text + data)


def fixture(path, kind):
    # The Rust test's small configuration (tests.rs `small`, two layers).
    cfg = dict(vocab=37, context=12, layers=2, width=16, heads=2, mlp_ratio=4,
               condition_tokens=9 if kind == "cross" else None, batch=2, ln_eps=1e-5)
    torch.manual_seed(5)
    model, gen = Gpt(cfg), torch.Generator().manual_seed(6)
    tokens, targets, cond = batch(cfg, gen)
    # Copies: the optimiser step below updates the parameters in place.
    tensors = {name: t.detach().clone() for name, t in model.state_dict().items()}
    loss = loss_of(model, cfg, tokens, targets, cond)
    loss.backward()
    opt = optimizer(model)
    opt.step()
    with torch.no_grad():
        after = loss_of(model, cfg, tokens, targets, cond)
    tensors["batch.tokens"] = tokens.reshape(-1).float()
    tensors["batch.targets"] = targets.reshape(-1).float()
    if cond is not None:
        tensors["batch.condition"] = cond.reshape(-1, cfg["width"])
    meta = {"config": json.dumps(cfg), "loss": repr(loss.item()), "loss_after_step": repr(after.item()),
            "torch": torch.__version__}
    write_safetensors(path, tensors, meta)


if __name__ == "__main__":
    if sys.argv[1] == "time":
        time_steps(sys.argv[2], int(sys.argv[3]), int(sys.argv[4]))
    else:
        fixture(sys.argv[2], sys.argv[3])
