#!/usr/bin/env bash
# Rigel's kernels against the reference libraries, interleaved in one run:
#   SGEMM vs numpy (OpenBLAS) at n = 512/1024/2048 on 1 and 2 threads, ratio Rigel/OpenBLAS;
#   gathered GEMM (20000 rows, 64 channels) vs Rigel's plain SGEMM on the same shape;
#   attention B=1, H=8, L=4096, D=64, forward and backward, vs torch scaled_dot_product_attention when
#   torch is importable.
# Each figure is the median over ROUNDS rounds, each round itself a median of timed runs after warm-up;
# for 1 thread a second table compares throughput per CPU-second, which preemption by others disturbs less.
# numpy comes from PyPI into a venv under target/; OpenBLAS runs with OPENBLAS_CORETYPE and
# OPENBLAS_L2_SIZE unset (for its process only) so it picks its own kernel, which is printed.
# torch comes from RIGEL_TORCH_PYTHON (an interpreter that imports torch, e.g. /work/pyenv-torch/bin/python)
# when set, else from the numpy venv or python3 if either imports it; without torch the SDPA column is skipped.
# Attention is timed in ROUNDS interleaved rounds too; every ratio is the median of per-round paired ratios.
# Each attention round also times `rigel bench fma-peak` (register-only FMA chains on every thread) per thread
# count: the host's arithmetic ceiling then, which its slow phases (cache pressure from neighbours) leave
# intact; attention's rates are then reported as fractions of it, with the fraction 1.5x torch would need.
# Elementwise ops of a training step ([16384, 1024]: add_bias, gelu, softmax, layer_norm, transpose, sum_last,
# forward and backward as `rigel bench elementwise` defines them) vs the same torch ops, interleaved likewise;
# RIGEL_VS=elementwise runs only that comparison (it needs torch, not numpy).
# Last, `rigel bench train-step` (gpt, gpt-cross) against its PyTorch twin `benches/gpt_twin.py`, interleaved
# the same way (the twin's parity with Rigel is the test models::gpt_bench::tests::twin_fixture_matches_pytorch).
# Usage: [RIGEL_TORCH_PYTHON=...] [RIGEL_BIN=...] [RIGEL_VS=elementwise] benches/vs_reference.sh [ROUNDS]   (default 3)
set -euo pipefail
cd "$(dirname "$0")/.."
ROUNDS="${1:-3}"
# RIGEL_BIN=path times another rigel build instead (e.g. a baseline commit's), without building.
RIGEL="${RIGEL_BIN:-target/release/rigel}"
if [ -z "${RIGEL_BIN:-}" ]; then cargo build --release --quiet --bin rigel; fi
median() { tr ' ' '\n' | grep -v '^$' | sort -g | awk '{a[NR]=$1} END {print (NR % 2) ? a[(NR+1)/2] : (a[NR/2] + a[NR/2+1]) / 2}'; }
spread() { tr ' ' '\n' | grep -v '^$' | sort -g | awk 'NR == 1 {lo = $1} {hi = $1} END {printf "%.2f-%.2f", lo, hi}'; }

# The torch twin of `rigel bench elementwise`: per op "name forward_ms backward_ms", medians of 7 timed runs
# after warm-up, on as many threads as Rigel's pool (all cores). Backward = the op's own backward kernel,
# as Rigel's node runs it: bias gradient g.sum(0), gelu_backward (tanh), _softmax_backward_data,
# native_layer_norm_backward (dx, dgamma, dbeta), the transposing copy of g, g broadcast over rows.
TORCH_ELEMENTWISE='
import sys, time
import torch
import torch.nn.functional as F
torch.set_num_threads(int(sys.argv[1]))
rows, cols = 16384, 1024
x, g = torch.rand(rows, cols) * 2 - 1, torch.rand(rows, cols) * 2 - 1
b, w = torch.rand(cols), torch.rand(cols)
y = torch.softmax(x, -1)
_, mean, rstd = torch.ops.aten.native_layer_norm(x, [cols], w, b, 1e-5)
gt, gs = torch.rand(cols, rows), torch.rand(rows, 1)
ops = {
    "add_bias": (lambda: x + b, lambda: g.sum(0)),
    "gelu": (lambda: F.gelu(x, approximate="tanh"),
             lambda: torch.ops.aten.gelu_backward(g, x, approximate="tanh")),
    "softmax": (lambda: torch.softmax(x, -1), lambda: torch._softmax_backward_data(g, y, -1, torch.float32)),
    "layer_norm": (lambda: F.layer_norm(x, [cols], w, b, 1e-5),
                   lambda: torch.ops.aten.native_layer_norm_backward(g, x, [cols], mean, rstd, w, b, [True, True, True])),
    "transpose": (lambda: x.t().contiguous(), lambda: gt.t().contiguous()),
    "sum_last": (lambda: x.sum(-1, keepdim=True), lambda: gs.expand(rows, cols).contiguous()),
}
def ms(f):
    start = time.perf_counter()
    while time.perf_counter() - start < 0.2:
        f()
    times = []
    for _ in range(7):
        s = time.perf_counter(); f(); times.append(time.perf_counter() - s)
    return sorted(times)[3] * 1e3
with torch.no_grad():
    for name, (forward, backward) in ops.items():
        print(name, ms(forward), ms(backward))
'

elementwise_vs_torch() {
    local torch_py=
    for candidate in ${RIGEL_TORCH_PYTHON:+"$RIGEL_TORCH_PYTHON"} python3; do
        if "$candidate" -c 'import torch' 2>/dev/null; then torch_py=$candidate; break; fi
    done
    echo
    echo "elementwise ops [16384, 1024], $(nproc) threads (ms, median of $ROUNDS rounds; torch/rigel: median of per-round ratios)"
    if [ -z "$torch_py" ]; then echo "torch not importable: skipped"; return; fi
    local threads; threads=$(nproc)
    declare -A RF RB TF TB QF QB
    local round name f b rigel torch
    for round in $(seq 1 "$ROUNDS"); do
        rigel_run() { rigel=$($RIGEL --threads "$threads" bench elementwise --json | "$torch_py" -c '
import json, sys
for line in sys.stdin:
    r = json.loads(line)
    print(r["shape"].split(":")[0], r["median_ms"], r["backward_ms"])'); }
        torch_run() { torch=$("$torch_py" -c "$TORCH_ELEMENTWISE" "$threads"); }
        if (( round % 2 )); then rigel_run; torch_run; else torch_run; rigel_run; fi
        while read -r name f b; do RF[$name]+=" $f"; RB[$name]+=" $b"; done <<< "$rigel"
        while read -r name f b; do
            TF[$name]+=" $f"; TB[$name]+=" $b"
            QF[$name]+=" $(echo "$f / $(echo "${RF[$name]}" | awk '{print $NF}')" | bc -l)"
            QB[$name]+=" $(echo "$b / $(echo "${RB[$name]}" | awk '{print $NF}')" | bc -l)"
        done <<< "$torch"
    done
    printf '%-11s %9s %9s %12s   %9s %9s %12s\n' op rigel torch torch/rigel "rigel bwd" "torch bwd" torch/rigel
    for name in add_bias gelu softmax layer_norm transpose sum_last; do
        printf '%-11s %9.2f %9.2f %5.2fx %-6s   %9.2f %9.2f %5.2fx %s\n' "$name" \
            "$(echo "${RF[$name]}" | median)" "$(echo "${TF[$name]}" | median)" "$(echo "${QF[$name]}" | median)" \
            "($(echo "${QF[$name]}" | spread))" "$(echo "${RB[$name]}" | median)" "$(echo "${TB[$name]}" | median)" \
            "$(echo "${QB[$name]}" | median)" "($(echo "${QB[$name]}" | spread))"
    done
}
if [ "${RIGEL_VS:-all}" = elementwise ]; then
    echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores (shared, noisy)"
    elementwise_vs_torch
    exit
fi

VENV=target/bench-venv
if [ ! -x "$VENV/bin/python" ]; then
    python3 -m venv "$VENV"
    "$VENV/bin/pip" install --quiet numpy threadpoolctl
fi
PY="env -u OPENBLAS_CORETYPE -u OPENBLAS_L2_SIZE $VENV/bin/python"

# One numpy measurement: args n threads -> "wall-clock GFLOP/s  GFLOP per CPU-second" (medians of 7 after
# warm-up). CPU time leaves out the time other processes held the cores; with 2 threads it also counts
# OpenBLAS's spin-waiting, so the CPU-time table below is for 1 thread only.
NUMPY_GEMM='
import sys, time
import numpy as np
from threadpoolctl import threadpool_limits
n, t = int(sys.argv[1]), int(sys.argv[2])
a = np.random.default_rng(0).random((n, n), dtype=np.float32)
b = np.random.default_rng(1).random((n, n), dtype=np.float32)
with threadpool_limits(limits=t):
    start = time.perf_counter()
    while time.perf_counter() - start < 0.2:
        a @ b
    times, cpu = [], []
    for _ in range(7):
        s, c = time.perf_counter(), time.process_time()
        a @ b
        times.append(time.perf_counter() - s); cpu.append(time.process_time() - c)
times.sort(); cpu.sort()
print(2 * n**3 / times[3] / 1e9, 2 * n**3 / cpu[3] / 1e9)
'
TORCH_SDPA='
import sys, time
import torch
torch.set_num_threads(int(sys.argv[1]))
q, k, v = (torch.randn(1, 8, 4096, 64) for _ in range(3))
f = torch.nn.functional.scaled_dot_product_attention
with torch.no_grad():
    f(q, k, v)
    times = []
    for _ in range(5):
        s = time.perf_counter(); f(q, k, v); times.append(time.perf_counter() - s)
times.sort()
print(times[2] * 1e3)
'
# The backward of the same call, timed alone (a forward builds its graph first each time).
TORCH_SDPA_BACKWARD='
import sys, time
import torch
torch.set_num_threads(int(sys.argv[1]))
q, k, v = (torch.randn(1, 8, 4096, 64, requires_grad=True) for _ in range(3))
f = torch.nn.functional.scaled_dot_product_attention
grad = torch.randn(1, 8, 4096, 64)
times = []
for _ in range(4):
    out = f(q, k, v)
    s = time.perf_counter(); out.backward(grad); times.append(time.perf_counter() - s)
times = sorted(times[1:])
print(times[1] * 1e3)
'

echo "machine: $(grep -m1 'model name' /proc/cpuinfo | cut -d: -f2 | xargs), $(nproc) cores (shared, noisy)"
$PY -c 'import numpy, threadpoolctl
for info in threadpoolctl.threadpool_info():
    print("numpy", numpy.__version__, "->", info["internal_api"], info.get("version"), "kernel:", info.get("architecture"))'
echo "rigel: $($RIGEL info | tr '\n' ' ')"

rigel_field() { # kernel size threads field
    $RIGEL --threads "$3" bench "$1" --size "$2" --json | "$VENV/bin/python" -c "import json,sys; print(json.loads(sys.stdin.readline())['$4'])"
}

# The host's speed drifts within seconds, so each round times the two sides back to back, in alternating
# order (odd rounds Rigel first, even rounds the competitor first), and the ratios reported are medians of
# these per-round pairs: a pair shares the host's state, while medians of the separate columns need not.
declare -A R O RC OC G P RATIO RATIO_CPU RATIO_G
for round in $(seq 1 "$ROUNDS"); do
    for t in 1 2; do
        for n in 512 1024 2048; do
            rigel_gemm() { line=$($RIGEL --threads "$t" bench gemm --size "$n" --json); }
            numpy_gemm() { read -r wall cpu <<< "$($PY -c "$NUMPY_GEMM" "$n" "$t")"; }
            if (( round % 2 )); then rigel_gemm; numpy_gemm; else numpy_gemm; rigel_gemm; fi
            r=$(echo "$line" | "$VENV/bin/python" -c "import json,sys; print(json.load(sys.stdin)['gflops'])")
            rc=$(echo "$line" | "$VENV/bin/python" -c "import json,sys; print(json.load(sys.stdin)['gflops_per_cpu_s'])")
            R[$t,$n]+=" $r"; RC[$t,$n]+=" $rc"; O[$t,$n]+=" $wall"; OC[$t,$n]+=" $cpu"
            RATIO[$t,$n]+=" $(echo "$r / $wall" | bc -l)"
            RATIO_CPU[$t,$n]+=" $(echo "$rc / $cpu" | bc -l)"
        done
        g=$(rigel_field gathered-gemm 20000x64 "$t" gflops)
        p=$(rigel_field gemm 20000x64x64 "$t" gflops)
        G[$t]+=" $g"; P[$t]+=" $p"; RATIO_G[$t]+=" $(echo "$g / $p" | bc -l)"
    done
done

echo
echo "SGEMM (GFLOP/s, median of $ROUNDS rounds; ratio: median of the per-round ratios, their range after it)"
printf '%-8s %-6s %10s %10s %8s\n' threads n rigel openblas ratio
for t in 1 2; do
    for n in 512 1024 2048; do
        r=$(echo "${R[$t,$n]}" | median); o=$(echo "${O[$t,$n]}" | median)
        printf '%-8s %-6s %10.1f %10.1f %7.2fx  (%s)\n' "$t" "$n" "$r" "$o" "$(echo "${RATIO[$t,$n]}" | median)" \
            "$(echo "${RATIO[$t,$n]}" | spread)"
    done
done

echo
echo "SGEMM, 1 thread, GFLOP per CPU-second (time the process actually held a core; median of $ROUNDS rounds)"
printf '%-6s %10s %10s %8s\n' n rigel openblas ratio
for n in 512 1024 2048; do
    r=$(echo "${RC[1,$n]}" | median); o=$(echo "${OC[1,$n]}" | median)
    printf '%-6s %10.1f %10.1f %7.2fx  (%s)\n' "$n" "$r" "$o" "$(echo "${RATIO_CPU[1,$n]}" | median)" \
        "$(echo "${RATIO_CPU[1,$n]}" | spread)"
done

echo
echo "gathered GEMM 20000 rows x 64 -> 64 vs plain SGEMM 20000x64x64 (GFLOP/s)"
for t in 1 2; do
    g=$(echo "${G[$t]}" | median); p=$(echo "${P[$t]}" | median)
    printf 'threads %s: gathered %.1f, plain %.1f, ratio %.2f (%s)\n' "$t" "$g" "$p" "$(echo "${RATIO_G[$t]}" | median)" \
        "$(echo "${RATIO_G[$t]}" | spread)"
done

echo
echo "attention B=1 H=8 L=4096 D=64, non-causal forward (ms, median of $ROUNDS rounds)"
TORCH_PY=
for candidate in ${RIGEL_TORCH_PYTHON:+"$RIGEL_TORCH_PYTHON"} "$VENV/bin/python" python3; do
    if "$candidate" -c 'import torch' 2>/dev/null; then TORCH_PY=$candidate; break; fi
done
if [ -n "${RIGEL_TORCH_PYTHON:-}" ] && [ "$TORCH_PY" != "$RIGEL_TORCH_PYTHON" ]; then
    echo "RIGEL_TORCH_PYTHON=$RIGEL_TORCH_PYTHON cannot import torch"
fi
if [ -n "$TORCH_PY" ]; then
    echo "torch $("$TORCH_PY" -c 'import torch; print(torch.__version__, "from", torch.__file__)')"
fi
# Work of one forward: QK^T and PV, 2 L^2 D multiply-adds per head, in GFLOP.
ATTENTION_GFLOP=$(echo "4 * 8 * 4096^2 * 64 / 10^9" | bc -l)
declare -A A T SPEEDUP PEAK RIGEL_OF_PEAK TORCH_OF_PEAK NEEDED_OF_PEAK
for round in $(seq 1 "$ROUNDS"); do
    for t in 1 2; do
        rigel_sdpa() { a=$(rigel_field attention 4096 "$t" median_ms); }
        torch_sdpa() { if [ -n "$TORCH_PY" ]; then tm=$("$TORCH_PY" -c "$TORCH_SDPA" "$t"); fi; }
        peak=$(rigel_field fma-peak 20 "$t" gflops)
        if (( round % 2 )); then rigel_sdpa; torch_sdpa; else torch_sdpa; rigel_sdpa; fi
        A[$t]+=" $a"; PEAK[$t]+=" $peak"
        RIGEL_OF_PEAK[$t]+=" $(echo "$ATTENTION_GFLOP / ($a / 1000) / $peak" | bc -l)"
        if [ -n "$TORCH_PY" ]; then
            T[$t]+=" $tm"; SPEEDUP[$t]+=" $(echo "$tm / $a" | bc -l)"
            TORCH_OF_PEAK[$t]+=" $(echo "$ATTENTION_GFLOP / ($tm / 1000) / $peak" | bc -l)"
            NEEDED_OF_PEAK[$t]+=" $(echo "1.5 * $ATTENTION_GFLOP / ($tm / 1000) / $peak" | bc -l)"
        fi
    done
done
for t in 1 2; do
    ms=$(echo "${A[$t]}" | median)
    if [ -n "$TORCH_PY" ]; then
        torch_ms=$(echo "${T[$t]}" | median)
        printf 'threads %s: rigel %.1f ms, torch sdpa %.1f ms, speed-up %.2fx (%s)\n' "$t" "$ms" "$torch_ms" \
            "$(echo "${SPEEDUP[$t]}" | median)" "$(echo "${SPEEDUP[$t]}" | spread)"
    else
        printf 'threads %s: rigel %.1f ms (torch not importable: SDPA comparison skipped)\n' "$t" "$ms"
    fi
done

echo
echo "attention against the FMA ceiling (GFLOP/s, medians of $ROUNDS rounds; fractions of the ceiling: medians of"
echo "the per-round fractions, their range after them; 'needs': the fraction a 1.5x speed-up over torch takes)"
for t in 1 2; do
    peak=$(echo "${PEAK[$t]}" | median); ms=$(echo "${A[$t]}" | median)
    line=$(printf 'threads %s: ceiling %.1f, rigel %.1f = %.2f (%s)' "$t" "$peak" \
        "$(echo "$ATTENTION_GFLOP * 1000 / $ms" | bc -l)" "$(echo "${RIGEL_OF_PEAK[$t]}" | median)" "$(echo "${RIGEL_OF_PEAK[$t]}" | spread)")
    if [ -n "$TORCH_PY" ]; then
        torch_ms=$(echo "${T[$t]}" | median)
        line+=$(printf ', torch %.1f = %.2f (%s), 1.5x torch needs %.2f (%s)' \
            "$(echo "$ATTENTION_GFLOP * 1000 / $torch_ms" | bc -l)" "$(echo "${TORCH_OF_PEAK[$t]}" | median)" \
            "$(echo "${TORCH_OF_PEAK[$t]}" | spread)" "$(echo "${NEEDED_OF_PEAK[$t]}" | median)" \
            "$(echo "${NEEDED_OF_PEAK[$t]}" | spread)")
    fi
    echo "$line"
done

echo
echo "attention backward, same shape (ms, median of $ROUNDS rounds)"
declare -A AB TB SPEEDUP_B
for round in $(seq 1 "$ROUNDS"); do
    for t in 1 2; do
        rigel_backward() { ab=$(rigel_field attention-backward 4096 "$t" median_ms); }
        torch_backward() { if [ -n "$TORCH_PY" ]; then tb=$("$TORCH_PY" -c "$TORCH_SDPA_BACKWARD" "$t"); fi; }
        if (( round % 2 )); then rigel_backward; torch_backward; else torch_backward; rigel_backward; fi
        AB[$t]+=" $ab"
        if [ -n "$TORCH_PY" ]; then TB[$t]+=" $tb"; SPEEDUP_B[$t]+=" $(echo "$tb / $ab" | bc -l)"; fi
    done
done
for t in 1 2; do
    ms=$(echo "${AB[$t]}" | median)
    if [ -n "$TORCH_PY" ]; then
        printf 'threads %s: rigel %.1f ms, torch sdpa backward %.1f ms, speed-up %.2fx (%s)\n' "$t" "$ms" \
            "$(echo "${TB[$t]}" | median)" "$(echo "${SPEEDUP_B[$t]}" | median)" "$(echo "${SPEEDUP_B[$t]}" | spread)"
    else
        printf 'threads %s: rigel %.1f ms (torch not importable: comparison skipped)\n' "$t" "$ms"
    fi
done

elementwise_vs_torch
echo
echo "train step: forward, loss, backward, AdamW of the benchmark GPT (benches/gpt_twin.py is its PyTorch twin;"
echo "ms, medians of $ROUNDS rounds; speed-up torch/rigel: median of the per-round ratios, their range after it)"
declare -A TS TT SPEEDUP_T
for round in $(seq 1 "$ROUNDS"); do
    for t in 1 2; do
        for size in gpt gpt-cross; do
            rigel_train() { ts=$(rigel_field train-step "$size" "$t" median_ms); }
            torch_train() {
                if [ -n "$TORCH_PY" ]; then tt=$("$TORCH_PY" benches/gpt_twin.py time "$size" "$t" 7 | cut -d' ' -f1); fi
            }
            if (( round % 2 )); then rigel_train; torch_train; else torch_train; rigel_train; fi
            TS[$t,$size]+=" $ts"
            if [ -n "$TORCH_PY" ]; then TT[$t,$size]+=" $tt"; SPEEDUP_T[$t,$size]+=" $(echo "$tt / $ts" | bc -l)"; fi
        done
    done
done
for t in 1 2; do
    for size in gpt gpt-cross; do
        ms=$(echo "${TS[$t,$size]}" | median)
        if [ -n "$TORCH_PY" ]; then
            printf 'threads %s %-9s: rigel %.1f ms, torch %.1f ms, speed-up %.2fx (%s)\n' "$t" "$size" "$ms" \
                "$(echo "${TT[$t,$size]}" | median)" "$(echo "${SPEEDUP_T[$t,$size]}" | median)" \
                "$(echo "${SPEEDUP_T[$t,$size]}" | spread)"
        else
            printf 'threads %s %-9s: rigel %.1f ms (torch not importable: comparison skipped)\n' "$t" "$size" "$ms"
        fi
    done
done
