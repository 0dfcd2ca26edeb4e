//! What parsing a long route map costs, for the limits (`MAX_ROUTE_BYTES`, `MAX_SEGMENTS`):
//! `cargo run --release -p pipebot-route --example parse_cost -- 10001 [rich]` generates a
//! valid map of that many segments (straights and 45° bends; `rich` adds slopes, flows,
//! obstacles, notes, dwells and measures: 132 bytes a segment against 59) and prints its
//! size, the parse time and the peak resident memory (Linux). Past `MAX_SEGMENTS` the map is
//! refused after its TOML parse, before any segment is validated: the figure is then the
//! refusal's cost.

use std::time::Instant;

use pipebot_route::RouteMap;

fn peak_rss_kb() -> Option<u64> {
    std::fs::read_to_string("/proc/self/status")
        .ok()?
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))?
        .trim()
        .trim_end_matches("kB")
        .trim()
        .parse()
        .ok()
}

fn route(n: usize, rich: bool) -> String {
    let mut s = String::from("version = 1\nname = \"generated\"\ndiameter_m = 0.3556\n");
    for i in 0..n {
        let turn = if i % 4 == 1 { "left" } else { "right" };
        match (i % 2 == 0, rich) {
            (true, true) => s.push_str(&format!(
                "\n[[segment]]\nkind = \"straight\"\nlength_m = {:.3}\ninclination_deg = 1.5\n\
                 flow_m_s = -0.2\nobstacles_at_m = [1.0, 3.0]\nnote = \"between hydrant {i} and \
                 valve\"\n",
                // 4–10 m: 1999 segments stay within MAX_ROUTE_LENGTH_M (7.4 km).
                4.0 + (i % 7) as f64
            )),
            (true, false) => s.push_str("\n[[segment]]\nkind = \"straight\"\nlength_m = 2.0\n"),
            (false, true) => s.push_str(&format!(
                "\n[[segment]]\nkind = \"bend\"\nangle_deg = 45\nradius_d = 1.5\nturn = \
                 \"{turn}\"\ndwell_s = 2\nmeasure = \"water-quality\"\n"
            )),
            (false, false) => s.push_str(&format!(
                "\n[[segment]]\nkind = \"bend\"\nangle_deg = 45\nradius_d = 1.5\nturn = \
                 \"{turn}\"\n"
            )),
        }
    }
    s
}

fn main() {
    let mut args = std::env::args().skip(1);
    let Some(n) = args.next().and_then(|a| a.parse::<usize>().ok()) else {
        eprintln!("usage: parse_cost SEGMENTS [rich]   (an odd count ends on a straight)");
        std::process::exit(2);
    };
    let rich = args.next().as_deref() == Some("rich");
    let text = route(n, rich);
    let before = peak_rss_kb();
    let t0 = Instant::now();
    let result = RouteMap::from_toml_str(&text, "generated");
    let took = t0.elapsed();
    println!(
        "{n} segments, {} bytes ({:.1} B/segment): {} in {:.1} ms, peak RSS {:?} -> {:?} kB",
        text.len(),
        text.len() as f64 / n.max(1) as f64,
        match &result {
            Ok(_) => "parsed".to_owned(),
            Err(e) => format!("refused ({:?})", e.kind()),
        },
        took.as_secs_f64() * 1e3,
        before,
        peak_rss_kb()
    );
}
