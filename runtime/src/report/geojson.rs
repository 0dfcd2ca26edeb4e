//! `--geojson`: one GeoJSON Point Feature per measurement, placed on the route's plan
//! coordinates (`start_x`/`start_y` and each segment's `end_x`/`end_y`, in the route's
//! `crs`) by interpolating its arc length between them.

use pipebot_route::RouteMap;
use serde_json::{Value, json};

use super::model::{Inspection, NEVER_CALIBRATED_DAYS, flag_words};

/// Why no GeoJSON can be written for `route` (`None`: it can).
pub fn unplaceable(route: Option<(&str, &RouteMap)>) -> Option<String> {
    match route {
        None => Some(
            "--geojson needs --route ROUTE.toml with plan coordinates (start_x/start_y and \
             end_x/end_y of the segments) to place the measurements"
                .into(),
        ),
        Some((file, r)) if r.plan_anchors().is_empty() => Some(format!(
            "--geojson: {file}: the route carries no plan coordinates (start_x/start_y and \
             end_x/end_y of the segments; `pipebot route import-epanet` writes them from the \
             model's [COORDINATES]), so the measurements cannot be placed on a map"
        )),
        Some(_) => None,
    }
}

/// The FeatureCollection of every measurement of every recording, as text.
pub fn geojson(inspections: &[Inspection], route: &RouteMap) -> String {
    let mut features = Vec::new();
    for ins in inspections {
        for r in &ins.rows {
            let Some((x, y)) = route.plan_point_at(r.arc_length_m) else {
                continue;
            };
            features.push(json!({
                "type": "Feature",
                "geometry": { "type": "Point", "coordinates": [x, y] },
                "properties": {
                    "recording": ins.label,
                    "robot": ins.summary.robot,
                    "mission": r.mission_id,
                    "config": r.config_index,
                    "config_name": r.config_name,
                    "quantity": r.quantity_key(),
                    "value": if r.has_value() { json!(r.value) } else { Value::Null },
                    "unit": r.unit(),
                    "arc_length_m": r.arc_length_m,
                    "sigma_m": r.std_m,
                    "flags": flag_words(r.flags),
                    "settling_s": r.settling_s,
                    "calibration_age_days": if r.calibration_age_days == NEVER_CALIBRATED_DAYS {
                        Value::Null
                    } else {
                        json!(r.calibration_age_days)
                    },
                    "utc_time": r.utc,
                }
            }));
        }
    }
    let mut fc = json!({
        "type": "FeatureCollection",
        "name": route.name(),
        "features": features,
    });
    if let Some(crs) = route.crs() {
        // The named-CRS member of GeoJSON 2008, which GDAL and QGIS read: plan coordinates of
        // a utility's model are rarely WGS 84 longitude and latitude.
        fc["crs"] = json!({ "type": "name", "properties": { "name": crs } });
    }
    serde_json::to_string_pretty(&fc).unwrap_or_default()
}
