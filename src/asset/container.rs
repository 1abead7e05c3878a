//! Byte-level containers around glTF: the GLB chunk layout (12-byte header, JSON chunk, optional BIN
//! chunk, all little-endian and 4-byte aligned), base64 data URIs and percent-encoded relative URIs.
//! Parsing checks every length against the input, so truncated or corrupt data gives an error, and bytes
//! that are neither a GLB nor JSON are said to be no glTF at all ([`gltf_parts`]).

use super::AssetError;

const GLB_MAGIC: u32 = 0x4654_6C67; // "glTF"
const CHUNK_JSON: u32 = 0x4E4F_534A; // "JSON"
const CHUNK_BIN: u32 = 0x004E_4942; // "BIN\0"

/// The two chunks of a GLB file.
pub struct Glb<'a> {
    pub json: &'a [u8],
    pub bin: Option<&'a [u8]>,
}

fn read_u32(bytes: &[u8], at: usize) -> Option<u32> {
    let word = bytes.get(at..at.checked_add(4)?)?;
    Some(u32::from_le_bytes([word[0], word[1], word[2], word[3]]))
}

/// True when the bytes start with the GLB magic.
pub fn is_glb(bytes: &[u8]) -> bool {
    read_u32(bytes, 0) == Some(GLB_MAGIC)
}

/// Splits a GLB file into its JSON and BIN chunks.
pub fn parse_glb(bytes: &[u8]) -> Result<Glb<'_>, AssetError> {
    let corrupt = |msg: String| AssetError::CorruptGlb(msg);
    if bytes.len() < 12 {
        return Err(corrupt(format!("file is {} bytes, shorter than the 12-byte header", bytes.len())));
    }
    if read_u32(bytes, 0) != Some(GLB_MAGIC) {
        return Err(corrupt("missing 'glTF' magic".into()));
    }
    let version = read_u32(bytes, 4).unwrap_or(0);
    if version != 2 {
        return Err(corrupt(format!("container version {version}, only 2 is supported")));
    }
    let declared = read_u32(bytes, 8).unwrap_or(0) as usize;
    if declared > bytes.len() {
        return Err(corrupt(format!(
            "header declares {declared} bytes but the file has {} (truncated)",
            bytes.len()
        )));
    }
    let body = &bytes[..declared];
    let mut at = 12;
    let mut json = None;
    let mut bin = None;
    while at < body.len() {
        let (Some(length), Some(kind)) = (read_u32(body, at), read_u32(body, at + 4)) else {
            return Err(corrupt(format!("chunk header at byte {at} is cut off")));
        };
        let start = at + 8;
        let end = start.checked_add(length as usize).filter(|&end| end <= body.len()).ok_or_else(|| {
            corrupt(format!("chunk at byte {at} declares {length} bytes past the end of the file"))
        })?;
        let data = &body[start..end];
        match kind {
            CHUNK_JSON if json.is_none() && at == 12 => json = Some(data),
            CHUNK_JSON => return Err(corrupt("the JSON chunk must come first and only once".into())),
            CHUNK_BIN if bin.is_none() && json.is_some() => bin = Some(data),
            CHUNK_BIN => return Err(corrupt("BIN chunk misplaced or repeated".into())),
            _ => {} // Unknown chunk types must be ignored.
        }
        at = end.next_multiple_of(4);
    }
    let json = json.ok_or_else(|| corrupt("no JSON chunk".into()))?;
    Ok(Glb { json, bin })
}

/// The JSON and optional BIN chunk of a GLB file, or the whole input as glTF JSON. Input that starts with
/// neither the GLB magic nor a JSON object (after whitespace and a byte-order mark) is not glTF.
pub fn gltf_parts(bytes: &[u8]) -> Result<(&[u8], Option<&[u8]>), AssetError> {
    if is_glb(bytes) {
        let glb = parse_glb(bytes)?;
        return Ok((glb.json, glb.bin));
    }
    let text = bytes.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(bytes);
    match text.iter().find(|b| !b.is_ascii_whitespace()) {
        Some(b'{') => Ok((bytes, None)),
        None => Err(AssetError::NotGltf("the file is empty".into())),
        Some(_) => {
            let start: Vec<String> = bytes.iter().take(4).map(|b| format!("{b:02x}")).collect();
            Err(AssetError::NotGltf(format!(
                "it starts with bytes {}, neither the GLB magic 'glTF' (67 6c 54 46) nor a JSON object",
                start.join(" ")
            )))
        }
    }
}

/// Assembles a GLB file; the JSON chunk is padded with spaces and the BIN chunk with zeros.
pub fn write_glb(json: &[u8], bin: &[u8]) -> Vec<u8> {
    let json_len = json.len().next_multiple_of(4);
    let bin_len = bin.len().next_multiple_of(4);
    let total = 12 + 8 + json_len + if bin.is_empty() { 0 } else { 8 + bin_len };
    let mut out = Vec::with_capacity(total);
    out.extend_from_slice(&GLB_MAGIC.to_le_bytes());
    out.extend_from_slice(&2u32.to_le_bytes());
    out.extend_from_slice(&(total as u32).to_le_bytes());
    out.extend_from_slice(&(json_len as u32).to_le_bytes());
    out.extend_from_slice(&CHUNK_JSON.to_le_bytes());
    out.extend_from_slice(json);
    out.resize(20 + json_len, b' ');
    if !bin.is_empty() {
        out.extend_from_slice(&(bin_len as u32).to_le_bytes());
        out.extend_from_slice(&CHUNK_BIN.to_le_bytes());
        out.extend_from_slice(bin);
        out.resize(total, 0);
    }
    out
}

const BASE64_ALPHABET: &[u8; 64] = b"ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";

/// Decodes standard base64 (padding optional, ASCII whitespace ignored); `None` on any other character.
pub fn base64_decode(text: &str) -> Option<Vec<u8>> {
    let mut out = Vec::with_capacity(text.len() / 4 * 3);
    let mut word = 0u32;
    let mut bits = 0;
    for c in text.bytes().filter(|c| !c.is_ascii_whitespace()) {
        if c == b'=' {
            break;
        }
        let value = BASE64_ALPHABET.iter().position(|&a| a == c)? as u32;
        word = word << 6 | value;
        bits += 6;
        if bits >= 8 {
            bits -= 8;
            out.push((word >> bits) as u8);
        }
    }
    Some(out)
}

/// The payload of a `data:` URI, or `None` when the URI is not one. Only base64 data URIs are valid glTF.
pub fn decode_data_uri(uri: &str) -> Option<Result<Vec<u8>, String>> {
    let rest = uri.strip_prefix("data:")?;
    Some(match rest.split_once(',') {
        Some((header, payload)) if header.ends_with(";base64") => {
            base64_decode(payload).ok_or_else(|| "data URI is not valid base64".to_string())
        }
        _ => Err("data URI is not base64-encoded".to_string()),
    })
}

/// Decodes `%XX` escapes of a relative URI; `None` for a malformed escape or non-UTF-8 result.
pub fn percent_decode(uri: &str) -> Option<String> {
    let bytes = uri.as_bytes();
    let mut out = Vec::with_capacity(bytes.len());
    let mut i = 0;
    while i < bytes.len() {
        if bytes[i] == b'%' {
            let hex = std::str::from_utf8(bytes.get(i + 1..i + 3)?).ok()?;
            out.push(u8::from_str_radix(hex, 16).ok()?);
            i += 3;
        } else {
            out.push(bytes[i]);
            i += 1;
        }
    }
    String::from_utf8(out).ok()
}

/// Percent-encodes a file name for a relative URI: every byte but RFC 3986's unreserved characters.
pub fn percent_encode(name: &str) -> String {
    name.bytes()
        .map(|b| match b {
            b'A'..=b'Z' | b'a'..=b'z' | b'0'..=b'9' | b'-' | b'.' | b'_' | b'~' => (b as char).to_string(),
            _ => format!("%{b:02X}"),
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Standard base64 with padding (the importer only decodes; tests need the encoder).
    fn base64_encode(bytes: &[u8]) -> String {
        let mut out = String::with_capacity(bytes.len().div_ceil(3) * 4);
        for group in bytes.chunks(3) {
            let word = (group[0] as u32) << 16
                | (*group.get(1).unwrap_or(&0) as u32) << 8
                | *group.get(2).unwrap_or(&0) as u32;
            for k in 0..4 {
                if k <= group.len() {
                    out.push(BASE64_ALPHABET[(word >> (18 - 6 * k) & 63) as usize] as char);
                } else {
                    out.push('=');
                }
            }
        }
        out
    }

    #[test]
    fn base64_round_trips_every_length() {
        for n in 0..20u8 {
            let data: Vec<u8> = (0..n).map(|i| i.wrapping_mul(37).wrapping_add(n)).collect();
            assert_eq!(base64_decode(&base64_encode(&data)).unwrap(), data);
        }
        assert_eq!(base64_encode(b"Man"), "TWFu");
        assert_eq!(base64_encode(b"Ma"), "TWE=");
        assert!(base64_decode("TW!u").is_none());
    }

    #[test]
    fn glb_round_trips_and_rejects_truncation() {
        let glb = write_glb(br#"{"asset":{"version":"2.0"}}"#, &[1, 2, 3]);
        let parsed = parse_glb(&glb).unwrap();
        assert!(parsed.json.starts_with(br#"{"asset""#));
        assert_eq!(&parsed.bin.unwrap()[..3], &[1, 2, 3]);
        for cut in 0..glb.len() {
            assert!(parse_glb(&glb[..cut]).is_err(), "cut at {cut}");
        }
    }

    #[test]
    fn neither_glb_nor_json_is_not_gltf() {
        for bytes in [&b"PK\x03\x04rest"[..], b"glTf\x02\0\0\0", b"  \n", b""] {
            assert!(matches!(gltf_parts(bytes), Err(AssetError::NotGltf(_))), "{bytes:?}");
        }
        let err = gltf_parts(b"PK\x03\x04").err().unwrap().to_string();
        assert!(err.contains("not a GLB or glTF file") && err.contains("50 4b 03 04"), "{err}");
        assert_eq!(gltf_parts(b" {\"asset\": 1}").unwrap(), (&b" {\"asset\": 1}"[..], None));
        assert!(matches!(gltf_parts(b"glTF\x01\0\0\0\x0c\0\0\0"), Err(AssetError::CorruptGlb(_))));
    }

    #[test]
    fn percent_decoding() {
        assert_eq!(percent_decode("a%20b.bin").unwrap(), "a b.bin");
        assert!(percent_decode("a%2").is_none());
        assert_eq!(percent_encode("my mesh #2.bin"), "my%20mesh%20%232.bin");
        assert_eq!(percent_decode(&percent_encode("ünï cödé.bin")).unwrap(), "ünï cödé.bin");
    }
}
