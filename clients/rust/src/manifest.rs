//! Named parameters: a solver's `manifest.json` (docs/PROTOCOL.md section 5) packs named blocks into p.

use crate::error::{Error, Result};
use serde_json::Value;
use std::path::Path;

/// What a parameter block holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BlockKind {
    /// A plain vector of `size` numbers.
    Plain,
    /// `count` circle slots of `item` numbers each.
    Circles,
    /// `count` segment slots of `item` numbers each.
    Segments,
}

/// One block of the parameter vector.
#[derive(Debug, Clone, PartialEq)]
pub struct Block {
    /// The block's name (`x0`, `circles`, ...).
    pub name: String,
    /// Its first index in p.
    pub offset: usize,
    /// Its length in p.
    pub size: usize,
    /// Plain or obstacle slots.
    pub kind: BlockKind,
    /// The value used when a request does not give the block.
    pub default: Option<Vec<f64>>,
    /// Numbers per obstacle slot (obstacle blocks).
    pub item: usize,
    /// Obstacle slots (obstacle blocks).
    pub count: usize,
    /// The value of an unused slot (obstacle blocks).
    pub pad: Vec<f64>,
}

/// The value of a named block in a request.
#[derive(Debug, Clone, PartialEq)]
pub enum Values {
    /// All of the block's numbers.
    Flat(Vec<f64>),
    /// Obstacle slots, one item each (the unused slots are padded).
    Items(Vec<Vec<f64>>),
}

impl From<Vec<f64>> for Values {
    fn from(v: Vec<f64>) -> Values {
        Values::Flat(v)
    }
}

impl From<&[f64]> for Values {
    fn from(v: &[f64]) -> Values {
        Values::Flat(v.to_vec())
    }
}

impl From<Vec<Vec<f64>>> for Values {
    fn from(v: Vec<Vec<f64>>) -> Values {
        Values::Items(v)
    }
}

/// The parts of a solver's manifest a client needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Manifest {
    /// The solver's name.
    pub name: String,
    /// Parameters.
    pub np: usize,
    /// Decision variables.
    pub nz: usize,
    /// Inputs per stage.
    pub nu: usize,
    /// Lagrange multipliers.
    pub ny: usize,
    /// The constraint groups, in the order of the UDP reply's group violations.
    pub groups: Vec<String>,
    /// The parameter blocks, in the order of p.
    pub parameters: Vec<Block>,
}

fn bad(what: &str) -> Error {
    Error::Input(format!("manifest: {}", what))
}

fn usize_of(v: &Value, key: &str) -> Result<usize> {
    v.get(key).and_then(Value::as_u64).map(|x| x as usize).ok_or_else(|| bad(&format!("\"{}\" missing or not a count", key)))
}

fn f64s_of(v: &Value, key: &str) -> Result<Option<Vec<f64>>> {
    match v.get(key) {
        None => Ok(None),
        Some(a) => {
            let a = a.as_array().ok_or_else(|| bad(&format!("\"{}\" is not an array", key)))?;
            a.iter().map(|x| x.as_f64().ok_or_else(|| bad(&format!("\"{}\" holds a non-number", key)))).collect::<Result<Vec<_>>>().map(Some)
        }
    }
}

impl Manifest {
    /// Read a `manifest.json` file.
    pub fn from_file<P: AsRef<Path>>(path: P) -> Result<Manifest> {
        let p = path.as_ref();
        let text = std::fs::read_to_string(p).map_err(|e| Error::Input(format!("{}: {}", p.display(), e)))?;
        Manifest::from_json(&text)
    }

    /// Parse a manifest's JSON text.
    pub fn from_json(text: &str) -> Result<Manifest> {
        let v: Value = serde_json::from_str(text).map_err(|e| bad(&format!("not JSON: {}", e)))?;
        let name = v.get("name").and_then(Value::as_str).ok_or_else(|| bad("\"name\" missing"))?.to_string();
        let groups = match v.get("groups") {
            None => Vec::new(),
            Some(g) => g
                .as_array()
                .ok_or_else(|| bad("\"groups\" is not an array"))?
                .iter()
                .map(|x| x.as_str().map(str::to_string).ok_or_else(|| bad("\"groups\" holds a non-string")))
                .collect::<Result<Vec<_>>>()?,
        };
        let blocks = v.get("parameters").and_then(Value::as_array).ok_or_else(|| bad("\"parameters\" missing"))?;
        let mut parameters = Vec::with_capacity(blocks.len());
        for b in blocks {
            let bname = b.get("name").and_then(Value::as_str).ok_or_else(|| bad("a parameter block without \"name\""))?;
            let kind = match b.get("kind").and_then(Value::as_str) {
                Some("plain") | None => BlockKind::Plain,
                Some("circles") => BlockKind::Circles,
                Some("segments") => BlockKind::Segments,
                Some(k) => return Err(bad(&format!("block {:?}: unknown kind {:?}", bname, k))),
            };
            let block = Block {
                name: bname.to_string(),
                offset: usize_of(b, "offset")?,
                size: usize_of(b, "size")?,
                kind,
                default: f64s_of(b, "default")?,
                item: if kind == BlockKind::Plain { 0 } else { usize_of(b, "item")? },
                count: if kind == BlockKind::Plain { 0 } else { usize_of(b, "count")? },
                pad: f64s_of(b, "pad")?.unwrap_or_default(),
            };
            if block.kind != BlockKind::Plain && (block.item * block.count != block.size || block.pad.len() != block.item) {
                return Err(bad(&format!("block {:?}: item x count is not its size, or pad is not one item", bname)));
            }
            parameters.push(block);
        }
        Ok(Manifest {
            name,
            np: usize_of(&v, "np")?,
            nz: usize_of(&v, "nz")?,
            nu: usize_of(&v, "nu")?,
            ny: usize_of(&v, "ny")?,
            groups,
            parameters,
        })
    }

    /// p from named blocks: obstacle blocks padded, defaults filled in.
    ///
    /// Fails naming the block that is unknown, too long or missing (without a default).
    pub fn parameter_vector(&self, blocks: &[(&str, Values)]) -> Result<Vec<f64>> {
        for (k, _) in blocks {
            if !self.parameters.iter().any(|b| b.name == *k) {
                let names: Vec<&str> = self.parameters.iter().map(|b| b.name.as_str()).collect();
                return Err(Error::Input(format!("unknown parameter block {:?}; blocks: {}", k, names.join(", "))));
            }
        }
        let mut p = vec![0.0; self.np];
        for b in &self.parameters {
            let given = blocks.iter().rev().find(|(k, _)| *k == b.name).map(|(_, v)| v);
            let flat: Vec<f64> = match (given, b.kind) {
                (Some(Values::Flat(v)), _) => v.clone(),
                (Some(Values::Items(items)), BlockKind::Plain) => items.concat(),
                (Some(Values::Items(items)), _) => {
                    if items.len() > b.count {
                        return Err(Error::Input(format!("{}: {} items but only {} slots", b.name, items.len(), b.count)));
                    }
                    let mut flat = Vec::with_capacity(b.size);
                    for (i, it) in items.iter().enumerate() {
                        if it.len() != b.item {
                            return Err(Error::Input(format!("{}[{}]: expected {} numbers, got {}", b.name, i, b.item, it.len())));
                        }
                        flat.extend_from_slice(it);
                    }
                    for _ in items.len()..b.count {
                        flat.extend_from_slice(&b.pad);
                    }
                    flat
                }
                (None, _) => match (&b.default, b.kind) {
                    (Some(d), _) => d.clone(),
                    (None, BlockKind::Circles) | (None, BlockKind::Segments) => b.pad.repeat(b.count),
                    (None, BlockKind::Plain) if b.size == 0 => Vec::new(),
                    (None, BlockKind::Plain) => {
                        return Err(Error::Input(format!("parameter block {:?} is missing and has no default", b.name)))
                    }
                },
            };
            if flat.len() != b.size {
                return Err(Error::Input(format!("{}: wrong length: provided {}, expected {}", b.name, flat.len(), b.size)));
            }
            if b.offset + b.size > p.len() {
                return Err(bad(&format!("block {:?} ends beyond np = {}", b.name, self.np)));
            }
            p[b.offset..b.offset + b.size].copy_from_slice(&flat);
        }
        Ok(p)
    }
}
