//! numpy arrays in msgpack, as openpi's `msgpack_numpy` packs them: a map with binary
//! keys `__ndarray__: true`, `data: <raw bytes>`, `dtype: "<f4"` (numpy's `dtype.str`)
//! and `shape: [..]`; numpy scalars as `__npgeneric__` maps. Arrays are C-contiguous.

use rmpv::Value;

use crate::error::BridgeError;

/// One numpy array.
#[derive(Clone, Debug, PartialEq)]
pub struct NdArray {
    /// numpy `dtype.str`: `<f4`, `<f8`, `|u1`, `<i8`, ...
    pub dtype: String,
    /// Shape.
    pub shape: Vec<usize>,
    /// C-order bytes.
    pub data: Vec<u8>,
}

fn key(k: &str) -> Value {
    Value::Binary(k.as_bytes().to_vec())
}

fn key_is(v: &Value, k: &str) -> bool {
    match v {
        Value::Binary(b) => b == k.as_bytes(),
        Value::String(s) => s.as_str() == Some(k),
        _ => false,
    }
}

/// The entry of map `m` under `k` (binary or string key).
pub fn get<'a>(m: &'a Value, k: &str) -> Option<&'a Value> {
    match m {
        Value::Map(entries) => entries.iter().find(|(key, _)| key_is(key, k)).map(|(_, v)| v),
        _ => None,
    }
}

impl NdArray {
    /// A float32 array.
    pub fn f32(shape: Vec<usize>, values: &[f32]) -> NdArray {
        NdArray { dtype: "<f4".into(), shape, data: values.iter().flat_map(|v| v.to_le_bytes()).collect() }
    }

    /// A uint8 array.
    pub fn u8(shape: Vec<usize>, data: Vec<u8>) -> NdArray {
        NdArray { dtype: "|u1".into(), shape, data }
    }

    /// Elements.
    pub fn len(&self) -> usize {
        self.shape.iter().product()
    }

    /// True for an array without elements.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The msgpack map openpi's unpacker turns into a numpy array.
    pub fn to_value(&self) -> Value {
        Value::Map(vec![
            (key("__ndarray__"), Value::Boolean(true)),
            (key("data"), Value::Binary(self.data.clone())),
            (key("dtype"), Value::String(self.dtype.clone().into())),
            (key("shape"), Value::Array(self.shape.iter().map(|d| Value::from(*d as u64)).collect())),
        ])
    }

    /// Reads an array map; the size must match shape x itemsize.
    pub fn from_value(v: &Value) -> Result<NdArray, BridgeError> {
        let bad = |m: &str| BridgeError::Malformed(format!("numpy array: {m}"));
        if get(v, "__ndarray__").is_none_or(|f| f.as_bool() != Some(true)) {
            return Err(bad("not an __ndarray__ map"));
        }
        let data = match get(v, "data") {
            Some(Value::Binary(b)) => b.clone(),
            _ => return Err(bad("no binary `data`")),
        };
        let dtype = match get(v, "dtype") {
            Some(Value::String(s)) => s.as_str().ok_or_else(|| bad("dtype is not UTF-8"))?.to_string(),
            Some(Value::Binary(b)) => String::from_utf8(b.clone()).map_err(|_| bad("dtype is not UTF-8"))?,
            _ => return Err(bad("no `dtype`")),
        };
        let shape = match get(v, "shape") {
            Some(Value::Array(a)) => a
                .iter()
                .map(|d| {
                    d.as_u64().map(|d| d as usize).ok_or_else(|| bad("shape entries must be non-negative integers"))
                })
                .collect::<Result<Vec<_>, _>>()?,
            _ => return Err(bad("no `shape`")),
        };
        let item = itemsize(&dtype).ok_or_else(|| bad(&format!("unsupported dtype {dtype:?}")))?;
        let n = shape.iter().try_fold(1usize, |a, d| a.checked_mul(*d)).ok_or_else(|| bad("shape overflows"))?;
        if n.checked_mul(item) != Some(data.len()) {
            return Err(bad(&format!("{} bytes for shape {shape:?} of {dtype}", data.len())));
        }
        Ok(NdArray { dtype, shape, data })
    }

    /// The values as f32 (from float32, float64 or integer arrays).
    pub fn to_f32(&self) -> Result<Vec<f32>, BridgeError> {
        let b = &self.data;
        let out = match self.dtype.as_str() {
            "<f4" => b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
            "<f8" => b.chunks_exact(8).map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32).collect(),
            "<i8" => b.chunks_exact(8).map(|c| i64::from_le_bytes(c.try_into().unwrap_or([0; 8])) as f32).collect(),
            "<i4" => b.chunks_exact(4).map(|c| i32::from_le_bytes([c[0], c[1], c[2], c[3]]) as f32).collect(),
            "|u1" => b.iter().map(|v| *v as f32).collect(),
            d => return Err(BridgeError::Malformed(format!("numpy array: dtype {d} is not numeric"))),
        };
        Ok(out)
    }
}

fn itemsize(dtype: &str) -> Option<usize> {
    Some(match dtype {
        "|u1" | "|i1" | "|b1" => 1,
        "<f2" | "<i2" | "<u2" => 2,
        "<f4" | "<i4" | "<u4" => 4,
        "<f8" | "<i8" | "<u8" => 8,
        _ => return None,
    })
}

/// Encodes a value to msgpack bytes.
pub fn pack(v: &Value) -> Vec<u8> {
    let mut out = Vec::new();
    // Writing into a Vec cannot fail.
    let _ = rmpv::encode::write_value(&mut out, v);
    out
}

/// Decodes msgpack bytes (one value, nothing after it).
pub fn unpack(bytes: &[u8]) -> Result<Value, BridgeError> {
    let mut rest = bytes;
    let v = rmpv::decode::read_value(&mut rest).map_err(|e| BridgeError::Malformed(format!("msgpack: {e}")))?;
    if !rest.is_empty() {
        return Err(BridgeError::Malformed(format!("msgpack: {} bytes after the value", rest.len())));
    }
    Ok(v)
}
