//! Bounds-checked decoding of glTF accessors (dense and sparse) from loaded buffers.
//!
//! Values come out flat, `count * components` long, row by row (matrices column-major as stored).
//! Every offset, stride and length is checked against the buffer, so a lying file gives
//! [`AssetError::InvalidAccessor`] instead of a panic.

use super::AssetError;
use gltf::accessor::{DataType, Dimensions};
use gltf::Accessor;

/// Most values an accessor without a buffer view may declare (it allocates them as zeros).
const MAX_VIEWLESS_VALUES: usize = 1 << 28;

/// The bytes of every buffer of a document, by buffer index.
pub struct Buffers {
    pub data: Vec<Vec<u8>>,
}

fn component_size(data_type: DataType) -> usize {
    match data_type {
        DataType::I8 | DataType::U8 => 1,
        DataType::I16 | DataType::U16 => 2,
        DataType::U32 | DataType::F32 => 4,
    }
}

fn read_component(bytes: &[u8], data_type: DataType) -> f64 {
    match data_type {
        DataType::I8 => bytes[0] as i8 as f64,
        DataType::U8 => bytes[0] as f64,
        DataType::I16 => i16::from_le_bytes([bytes[0], bytes[1]]) as f64,
        DataType::U16 => u16::from_le_bytes([bytes[0], bytes[1]]) as f64,
        DataType::U32 => u32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as f64,
        DataType::F32 => f32::from_le_bytes([bytes[0], bytes[1], bytes[2], bytes[3]]) as f64,
    }
}

/// Largest value of a normalised integer type (glTF maps it to 1.0; signed types clamp at -1).
fn normalised_scale(data_type: DataType) -> f64 {
    match data_type {
        DataType::I8 => 127.0,
        DataType::U8 => 255.0,
        DataType::I16 => 32767.0,
        DataType::U16 => 65535.0,
        DataType::U32 | DataType::F32 => 1.0,
    }
}

impl Buffers {
    /// The bytes of a buffer view, or `None` when it does not lie inside its buffer.
    pub fn view(&self, view: &gltf::buffer::View) -> Option<&[u8]> {
        let buffer = self.data.get(view.buffer().index())?;
        buffer.get(view.offset()..view.offset().checked_add(view.length())?)
    }

    /// The bytes of a buffer view, checked to lie inside its buffer.
    fn view_bytes(&self, view: &gltf::buffer::View, accessor: usize) -> Result<&[u8], AssetError> {
        self.view(view).ok_or_else(|| AssetError::InvalidAccessor {
            index: accessor,
            reason: format!(
                "buffer view {} (offset {}, length {}) runs past the end of its buffer",
                view.index(),
                view.offset(),
                view.length()
            ),
        })
    }

    /// Reads `count` elements of `components` values each from `bytes` at `offset` with `stride`.
    #[allow(clippy::too_many_arguments)]
    fn read_elements(
        &self,
        bytes: &[u8],
        offset: usize,
        stride: usize,
        count: usize,
        components: usize,
        data_type: DataType,
        accessor: usize,
        out: &mut Vec<f64>,
    ) -> Result<(), AssetError> {
        let size = component_size(data_type);
        let element = size * components;
        if count == 0 {
            return Ok(());
        }
        let needed = (count - 1).checked_mul(stride).and_then(|s| s.checked_add(offset + element));
        if needed.is_none_or(|n| n > bytes.len()) {
            return Err(AssetError::InvalidAccessor {
                index: accessor,
                reason: format!(
                    "{count} elements of {element} bytes (stride {stride}, offset {offset}) do not fit in {} bytes",
                    bytes.len()
                ),
            });
        }
        out.reserve(count * components);
        for i in 0..count {
            let start = offset + i * stride;
            for c in 0..components {
                out.push(read_component(&bytes[start + c * size..], data_type));
            }
        }
        Ok(())
    }

    /// Raw component values (integers as their value, no normalisation), sparse substitution applied.
    fn raw_values(&self, accessor: &Accessor) -> Result<Vec<f64>, AssetError> {
        let index = accessor.index();
        let invalid = |reason: String| AssetError::InvalidAccessor { index, reason };
        let data_type = accessor.data_type();
        let components = accessor.dimensions().multiplicity();
        let size = component_size(data_type);
        if matches!(accessor.dimensions(), Dimensions::Mat2 | Dimensions::Mat3) && size < 4 {
            return Err(invalid("padded small-component matrices are not supported".into()));
        }
        let count = accessor.count();
        let element = size * components;
        let mut values = Vec::new();
        match accessor.view() {
            Some(view) => {
                let bytes = self.view_bytes(&view, index)?;
                let stride = view.stride().unwrap_or(element);
                if stride < element {
                    return Err(invalid(format!(
                        "byte stride {stride} is smaller than the {element}-byte element"
                    )));
                }
                self.read_elements(
                    bytes,
                    accessor.offset(),
                    stride,
                    count,
                    components,
                    data_type,
                    index,
                    &mut values,
                )?;
            }
            None => {
                // Without a view the accessor is all zeros; cap it so a lying count cannot exhaust memory.
                let total = count.checked_mul(components).filter(|&n| n <= MAX_VIEWLESS_VALUES);
                values = vec![
                    0.0;
                    total.ok_or_else(|| invalid(format!(
                        "count {count} is too large without a buffer view"
                    )))?
                ];
            }
        }
        if let Some(sparse) = accessor.sparse() {
            let sparse_count = sparse.count();
            let indices = sparse.indices();
            let index_type = match indices.index_type() {
                gltf::accessor::sparse::IndexType::U8 => DataType::U8,
                gltf::accessor::sparse::IndexType::U16 => DataType::U16,
                gltf::accessor::sparse::IndexType::U32 => DataType::U32,
            };
            let mut targets = Vec::new();
            let index_bytes = self.view_bytes(&indices.view(), index)?;
            let index_size = component_size(index_type);
            self.read_elements(
                index_bytes,
                indices.offset(),
                index_size,
                sparse_count,
                1,
                index_type,
                index,
                &mut targets,
            )?;
            let mut replacements = Vec::new();
            let value_view = sparse.values().view();
            let value_bytes = self.view_bytes(&value_view, index)?;
            let value_offset = sparse.values().offset();
            self.read_elements(
                value_bytes,
                value_offset,
                element,
                sparse_count,
                components,
                data_type,
                index,
                &mut replacements,
            )?;
            for (k, &target) in targets.iter().enumerate() {
                let target = target as usize;
                if target >= count {
                    return Err(invalid(format!("sparse index {target} is not below the count {count}")));
                }
                values[target * components..(target + 1) * components]
                    .copy_from_slice(&replacements[k * components..(k + 1) * components]);
            }
        }
        Ok(values)
    }

    /// Float values: float accessors as stored, normalised integer accessors mapped to [0, 1] / [-1, 1].
    /// `expected` lists the accepted shapes.
    pub fn floats(&self, accessor: &Accessor, expected: &[Dimensions]) -> Result<Vec<f32>, AssetError> {
        self.check_dimensions(accessor, expected)?;
        let data_type = accessor.data_type();
        if data_type != DataType::F32 && !accessor.normalized() {
            return Err(AssetError::InvalidAccessor {
                index: accessor.index(),
                reason: format!("expected float or normalised integer components, found {data_type:?}"),
            });
        }
        let values = self.raw_values(accessor)?.into_iter();
        Ok(if data_type == DataType::F32 {
            values.map(|v| v as f32).collect()
        } else {
            let scale = normalised_scale(data_type);
            values.map(|v| (v / scale).max(-1.0) as f32).collect()
        })
    }

    /// Unsigned integer values (u8, u16 or u32, not normalised), e.g. indices and joint indices.
    pub fn uints(&self, accessor: &Accessor, expected: &[Dimensions]) -> Result<Vec<u32>, AssetError> {
        self.check_dimensions(accessor, expected)?;
        let data_type = accessor.data_type();
        if !matches!(data_type, DataType::U8 | DataType::U16 | DataType::U32) || accessor.normalized() {
            return Err(AssetError::InvalidAccessor {
                index: accessor.index(),
                reason: format!("expected unsigned integer components, found {data_type:?}"),
            });
        }
        Ok(self.raw_values(accessor)?.into_iter().map(|v| v as u32).collect())
    }

    fn check_dimensions(&self, accessor: &Accessor, expected: &[Dimensions]) -> Result<(), AssetError> {
        if expected.contains(&accessor.dimensions()) {
            Ok(())
        } else {
            Err(AssetError::InvalidAccessor {
                index: accessor.index(),
                reason: format!("expected {expected:?}, found {:?}", accessor.dimensions()),
            })
        }
    }
}
