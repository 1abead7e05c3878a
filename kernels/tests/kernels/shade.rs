//! Band shading: every ISA against the one-pixel-at-a-time reference, bit for bit, with and without
//! vertex normals and colours, lit from the eye or a fixed direction, on runs of one triangle, background,
//! degenerate triangles, zero and non-finite normals and out-of-range or NaN colours.

use crate::support::values;
use rigel_kernels::isa;
use rigel_kernels::raster::{BandBuffer, NO_TRIANGLE};
use rigel_kernels::shade::*;

const TRIANGLES: usize = 40;

/// Each triangle's corners; a few degenerate, with zero or NaN normals, or with out-of-range colours.
fn mesh(seed: u64) -> Vec<Corners> {
    let v = values(seed, TRIANGLES * 27);
    v.chunks(27)
        .enumerate()
        .map(|(i, r)| {
            let triple = |first: usize, scale: f32, offset: f32| {
                [0, 1, 2].map(|c| [0, 1, 2].map(|a| r[first + c * 3 + a] * scale + offset))
            };
            let mut c = Corners {
                positions: triple(0, 2.0, 0.0),
                normals: triple(9, 1.0, 0.0),
                colors: triple(18, 0.8, 0.5),
            };
            match i % 9 {
                1 => c.positions[2] = c.positions[0],
                2 => c.normals = [[0.0; 3]; 3],
                3 => c.normals[1][0] = f32::NAN,
                4 => c.colors[0] = [f32::NAN, 2.0, -1.0],
                5 => c.normals[2] = [f32::INFINITY, 0.0, 0.0],
                _ => {}
            }
            c
        })
        .collect()
}

/// A band of `width` x `rows` pixels: runs of triangles, background, and stale weights under it.
fn band(seed: u64, width: usize, rows: usize) -> BandBuffer {
    let mut buffer = BandBuffer::default();
    buffer.clear(width, rows, rows);
    let r = values(seed, width * rows * 5);
    let mut triangle = 0;
    for k in 0..width * rows {
        let p = &r[k * 5..k * 5 + 5];
        if p[0] > 0.6 {
            triangle = ((p[1] * 0.5 + 0.5) * TRIANGLES as f32) as u32 % TRIANGLES as u32;
        }
        let background = p[0] < -0.5;
        buffer.triangle[k] = if background { NO_TRIANGLE } else { triangle };
        buffer.inv_depth[k] = if background { 0.0 } else { 0.3 + 0.2 * p[2] };
        let w = [p[3].abs(), p[4].abs(), 1.0 - (p[3].abs() + p[4].abs()) * 0.5];
        for (plane, w) in buffer.weights.iter_mut().zip(w) {
            plane[k] = w * buffer.inv_depth[k];
        }
    }
    buffer
}

type Pixel = (usize, [u32; 3], [u32; 3]);

fn bits(k: usize, color: [f32; 3], normal: [f32; 3]) -> Pixel {
    (k, color.map(f32::to_bits), normal.map(f32::to_bits))
}

#[test]
fn every_isa_matches_reference_bit_for_bit() {
    let corners = mesh(3);
    for (width, rows, pixels) in [(64, 16, 64 * 16), (37, 5, 37 * 5), (37, 5, 37 * 3 + 7)] {
        let buffer = band(width as u64, width, rows);
        for mask in 0..16u32 {
            let lighting = Lighting {
                eye: [0.5, 3.0, 4.0],
                light_direction: (mask & 4 != 0).then_some([0.3, -1.0, 0.2]),
                ambient: 0.3,
                shaded: mask & 8 == 0,
                base_color: [0.8, 0.6, 1.5],
                background: [0.1, 0.2, 0.3],
                vertex_normals: mask & 1 != 0,
                vertex_colors: mask & 2 != 0,
            };
            let mut want = Vec::new();
            shade_reference(
                &buffer,
                pixels,
                &lighting,
                |t| corners[t as usize],
                |k, c, n| want.push(bits(k, c, n)),
            );
            assert_eq!(want.len(), pixels);
            assert!(want.iter().all(|(_, c, _)| c.iter().all(|&c| f32::from_bits(c) <= 1.5)));
            for isa in isa::supported() {
                let mut got = Vec::new();
                shade_with(
                    isa,
                    &buffer,
                    pixels,
                    &lighting,
                    |t| corners[t as usize],
                    |k, c, n| got.push(bits(k, c, n)),
                );
                assert_eq!(got, want, "{isa:?}, {width}x{rows} band, {pixels} pixels, lighting {mask}");
            }
        }
    }
}

#[test]
fn colours_are_clamped_and_never_nan() {
    let corners = mesh(5);
    let buffer = band(9, 40, 4);
    let lighting = Lighting {
        eye: [0.0, 0.0, 5.0],
        light_direction: None,
        ambient: 0.3,
        shaded: true,
        base_color: [0.8; 3],
        background: [0.0; 3],
        vertex_normals: true,
        vertex_colors: true,
    };
    shade(
        &buffer,
        160,
        &lighting,
        |t| corners[t as usize],
        |_, color, normal| {
            assert!(color.iter().all(|c| (0.0..=1.0).contains(c)), "colour {color:?}");
            assert!(normal.iter().all(|n| n.is_finite()), "normal {normal:?}");
        },
    );
}
