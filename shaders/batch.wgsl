// Batch assembly on the device (vbpr's GPU-resident frame store, src/data/gpu_batch.rs).
//
// Every output element is one float pixel of one stacked observation of one batch row:
// out[half][j][c][y][x], half 0 = obs, 1 = next obs (n steps later), c = 3·k + colour for
// stacked frame k. The frame it reads comes from the per-sample stack table (computed once on
// the host from the episode boundaries, so no sample crosses an episode end), the pixel from the
// random shift with edge replication: source = clamp(i + shift − pad, 0, size − 1), exactly the
// CPU path's crop. Frames are uint8, four to a u32 word, little-endian. The result is the byte
// as a float (0–255), the value the CPU path hands the encoder.
//
// Buffers (one binding each, all used, in this order):
//   0 frames      u32 words of the uint8 frame store, frame r at byte r · 3 · size²
//   1 stacks      per sample: frame_stack rows of the obs stack, then frame_stack of next obs
//   2 picks       per batch row: sample, obs dx, obs dy, next dx, next dy ({{PICK_STRIDE}} words)
//   3 out         f32, halves · batch · 3·frame_stack · size²
//   4 params      the Params struct
//
// The placeholders in double braces are filled in by src/data/gpu_batch.rs when it loads this: the
// workgroup size, the picks stride and the Params struct are defined there, once.

struct Params {
{{PARAMS_FIELDS}}
}

@group(0) @binding(0) var<storage, read_write> frames: array<u32>;
@group(0) @binding(1) var<storage, read_write> stacks: array<u32>;
@group(0) @binding(2) var<storage, read_write> picks: array<u32>;
@group(0) @binding(3) var<storage, read_write> out: array<f32>;
@group(0) @binding(4) var<storage, read_write> params: Params;

// The crop's source index along one axis.
fn source(i: u32, shift: u32, pad: u32, size: u32) -> u32 {
    let s = i + shift;
    if (s < pad) {
        return 0u;
    }
    return min(s - pad, size - 1u);
}

@compute @workgroup_size({{WORKGROUP}})
fn main(@builtin(workgroup_id) wid: vec3<u32>, @builtin(local_invocation_index) lid: u32) {
    let size = params.size;
    let pad = params.pad;
    let fs = params.frame_stack;
    let batch = params.batch;
    let halves = params.halves;
    let groups_x = params.groups_x;
    let plane = size * size;
    let channels = 3u * fs;
    let per_sample = channels * plane;
    let i = (wid.y * groups_x + wid.x) * {{WORKGROUP}}u + lid;
    if (i >= halves * batch * per_sample) {
        return;
    }
    let half = i / (batch * per_sample);
    let r = i % (batch * per_sample);
    let j = r / per_sample;
    let c = (r / plane) % channels;
    let p = r % plane;
    let sample = picks[j * {{PICK_STRIDE}}u];
    let dx = picks[j * {{PICK_STRIDE}}u + 1u + 2u * half];
    let dy = picks[j * {{PICK_STRIDE}}u + 2u + 2u * half];
    let row = stacks[sample * 2u * fs + half * fs + c / 3u];
    let y = source(p / size, dy, pad, size);
    let x = source(p % size, dx, pad, size);
    let byte = row * 3u * plane + (c % 3u) * plane + y * size + x;
    let word = frames[byte >> 2u];
    out[i] = f32((word >> ((byte & 3u) * 8u)) & 255u);
}
