//! Readers for the fixture JSON (`fixtures/metadrive/safe_maps_*.json`, the scenario files of
//! [`super::env::ScenarioSource::Recorded`]): keyed fields, points, road ids, lane indices and line
//! pairs, shared by the loaders of maps ([`super::map`]), accident objects ([`super::accidents`])
//! and recorded traffic ([`super::traffic`]).

use serde_json::Value;

use super::network::{LaneIndex, RoadId};

/// What is wrong with a value: the message of [`super::map::MapError::Format`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub(super) struct FormatError(pub(super) String);

/// The array under `key`.
pub(super) fn arr<'a>(v: &'a Value, key: &str) -> Result<&'a Vec<Value>, FormatError> {
    v.get(key)
        .and_then(Value::as_array)
        .ok_or_else(|| FormatError(format!("missing array {key:?}")))
}

/// The number under `key`.
pub(super) fn num(v: &Value, key: &str) -> Result<f64, FormatError> {
    v.get(key)
        .and_then(Value::as_f64)
        .ok_or_else(|| FormatError(format!("missing number {key:?}")))
}

/// The string under `key`.
pub(super) fn string(v: &Value, key: &str) -> Result<String, FormatError> {
    v.get(key)
        .and_then(Value::as_str)
        .map(String::from)
        .ok_or_else(|| FormatError(format!("missing string {key:?}")))
}

/// `[x, y]`.
pub(super) fn point(v: Option<&Value>) -> Result<[f64; 2], FormatError> {
    let a = v
        .and_then(Value::as_array)
        .ok_or_else(|| FormatError("missing point".into()))?;
    match (
        a.first().and_then(Value::as_f64),
        a.get(1).and_then(Value::as_f64),
    ) {
        (Some(x), Some(y)) if a.len() == 2 => Ok([x, y]),
        _ => Err(FormatError("point is not [x, y]".into())),
    }
}

/// A road `[from, to]`.
pub(super) fn road_id(v: Option<&Value>) -> Result<RoadId, FormatError> {
    let a = v
        .and_then(Value::as_array)
        .ok_or_else(|| FormatError("missing road".into()))?;
    match (
        a.first().and_then(Value::as_str),
        a.get(1).and_then(Value::as_str),
    ) {
        (Some(f), Some(t)) if a.len() == 2 => Ok(RoadId::new(f, t)),
        _ => Err(FormatError("road is not [from, to]".into())),
    }
}

/// A lane index `[from, to, i]`.
pub(super) fn lane_index(v: Option<&Value>) -> Result<LaneIndex, FormatError> {
    let a = v
        .and_then(Value::as_array)
        .filter(|a| a.len() == 3)
        .ok_or_else(|| FormatError("missing lane index [from, to, i]".into()))?;
    match (
        a.first().and_then(Value::as_str),
        a.get(1).and_then(Value::as_str),
        a.get(2).and_then(Value::as_u64),
    ) {
        (Some(f), Some(t), Some(i)) => Ok(LaneIndex::new(f, t, i as usize)),
        _ => Err(FormatError("lane index is not [from, to, i]".into())),
    }
}

/// A pair of names `[left, right]`, each read with `parse`.
pub(super) fn line_pair<T>(
    v: Option<&Value>,
    parse: fn(&str) -> Option<T>,
) -> Result<[T; 2], FormatError> {
    let a = v
        .and_then(Value::as_array)
        .ok_or_else(|| FormatError("missing line pair".into()))?;
    let get = |i: usize| {
        a.get(i)
            .and_then(Value::as_str)
            .and_then(parse)
            .ok_or_else(|| FormatError(format!("bad line entry {:?}", a.get(i))))
    };
    Ok([get(0)?, get(1)?])
}

/// `[x, y]`, or `None` (for loaders with errors of their own).
pub(super) fn json_point(v: Option<&Value>) -> Option<[f64; 2]> {
    point(v).ok()
}

/// `[from, to, id]`, or `None`.
pub(super) fn json_lane_index(v: Option<&Value>) -> Option<LaneIndex> {
    lane_index(v).ok()
}

/// `[from, to]`, or `None`.
pub(super) fn json_road(v: Option<&Value>) -> Option<RoadId> {
    road_id(v).ok()
}
