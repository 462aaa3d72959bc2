//! Docs that cannot drift. Speed and accuracy are measured in two places, `docs/benchmarks.md`
//! (with `docs/benchmarks.json`, written by `bench/run`) and `docs/accuracy.md` (with the model
//! card `weights/gnac-mbv2.md`). Every other document that quotes a performance or accuracy
//! figure (a number in ms, req/s, requests/s, images/s, %, GFLOP/s, minutes, or a ratio such as
//! `1.6x`, `30 times`, `three times`) must do one of:
//! - link to those documents instead of copying the number (preferred);
//! - be listed in [`CHECKED`]: the figure is compared here with `docs/benchmarks.json` or the
//!   model card, so a new benchmark run or model that changes it fails this test until the
//!   document says the new figure;
//! - be listed in [`DESIGN`]: a design constant (a default, a limit, a setting), with why;
//! - stand inside `<!-- measured: TOOL ... -->` ... `<!-- /measured -->` in one of the
//!   [`RECORDS`]: the document's own record of a measurement made by TOOL (an existing script or a
//!   `trigrasp` command), not a copy of another document's figure.
//!
//! Every entry of the lists must still match a figure, so a stale entry fails too.

use std::path::{Path, PathBuf};

/// The documents measured figures come from; every other `docs/*.md` is scanned.
const SOURCES: &[&str] = &["docs/benchmarks.md", "docs/accuracy.md", "docs/benchmarks-gpu.md"];

/// Scanned besides `docs/*.md`.
const TOP_LEVEL: &[&str] = &[
    "README.md",
    "ARCHITECTURE.md",
    "deploy/README.md",
    "train/README.md",
    "clients/python/README.md",
];

/// Documents that record measurements of their own (inside `measured` fences only).
const RECORDS: &[&str] = &["deploy/README.md", "docs/reliability.md", "docs/gpu-conv-kernels.md"];

/// Where a checked figure comes from.
enum Source {
    /// A number in `docs/benchmarks.json` (a JSON pointer).
    Json(&'static str),
    /// The ratio of two numbers of `docs/benchmarks.json`.
    Ratio(&'static str, &'static str),
    /// Text of the model card `weights/gnac-mbv2.md` that holds the figure as written.
    Card(&'static str),
}

/// A figure quoted outside the sources and checked against them: `phrase` is the text around it
/// in `file` (whitespace runs count as one space), `figure` the figure as written in it.
struct Checked {
    file: &'static str,
    phrase: &'static str,
    figure: &'static str,
    source: Source,
}

const CHECKED: &[Checked] = &[
    Checked {
        file: "deploy/README.md",
        phrase: "100.3 requests/s with a p50 of 9.8 ms",
        figure: "100.3",
        source: Source::Json("/trigrasp serve http c1/requests_per_s"),
    },
    Checked {
        file: "deploy/README.md",
        phrase: "100.3 requests/s with a p50 of 9.8 ms",
        figure: "9.8",
        source: Source::Json("/trigrasp serve http c1/median_ms"),
    },
    Checked {
        file: "deploy/README.md",
        phrase: "lavapipe, 81x slower than `cpu`",
        figure: "81",
        source: Source::Ratio("/trigrasp software (llvmpipe)/median_ms", "/trigrasp cpu/median_ms"),
    },
    Checked {
        file: "docs/reference.md",
        phrase: "(83.5 min on 2 CPU threads)",
        figure: "83.5",
        source: Source::Card("training time so far: 83.5 min on CPU, 2 threads"),
    },
    Checked {
        file: "docs/reference.md",
        phrase: "triangle metric 92.31% IW",
        figure: "92.31",
        source: Source::Card("base d = 40) | 92.31% (300/325) |"),
    },
    Checked {
        file: "docs/reference.md",
        phrase: "88.72% OW",
        figure: "88.72",
        source: Source::Card("base d = 40) | 88.72% (291/328) |"),
    },
];

/// Design constants: (file, the phrase holding the figure, why it is not a measurement).
const DESIGN: &[(&str, &str, &str)] = &[
    ("deploy/README.md", "2 to 8 replicas at 70% of the CPU request", "the HPA's target"),
    ("deploy/README.md", "what the autoscaler's 70% refers to", "the HPA's target"),
    ("deploy/README.md", "uses up to 200% of it", "the 2-CPU limit over the 1-CPU request"),
    ("deploy/README.md", "sampled every 50 ms", "deploy/measure-rss.py's sampling period"),
    ("docs/reference.md", "they sleep after 2 ms without work", "team::SPIN"),
    (
        "docs/reference.md",
        "F(4x4, 3x3), 4x fewer multiplications",
        "36 against 144 products a tile",
    ),
    ("docs/reference.md", "window scale 0.6x-1.5x", "the sweep's range, eval::SWEEP_SCALES"),
    ("docs/reference.md", "f32 runs 100 times after 10 warm-ups", "bench/gpu's --runs default"),
    ("docs/service.md", "buckets 1 ms to 30 s", "the stage histograms' buckets"),
    ("train/README.md", "lr halved at 50/75/90% of the budget", "--budget-milestones' default"),
    ("train/README.md", "a hard stop inside 8 minutes", "train/gpu's STOP_MIN plus validation"),
    ("train/README.md", "give it about 9 minutes", "the time to give train/gpu's 8-minute stop"),
    ("train/README.md", "fit in the GPU's 6.5 minutes", "train/gpu's --stop-after-min default"),
    ("train/README.md", "a GPU host in under 8 minutes", "train/gpu's hard stop"),
    ("docs/service.md", "retried after 50 ms", "the accept loop's back-off"),
    (
        "docs/spatial.md",
        "A camera twice as far away gets half the side",
        "geometry, not a measurement",
    ),
];

/// Number words that make a ratio figure with "times".
const WORDS: &[&str] =
    &["twice", "two", "three", "four", "five", "six", "seven", "eight", "nine", "ten"];

/// Units after a number (one space allowed before them); `x` must follow the number directly.
const UNITS: &[&str] =
    &["ms", "req/s", "requests/s", "images/s", "%", "GFLOP/s", "times", "minutes", "minute", "min"];

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// The scanned documents, relative to the repository root.
fn scanned() -> Vec<String> {
    let mut files: Vec<String> = TOP_LEVEL.iter().map(|f| f.to_string()).collect();
    let mut docs: Vec<String> = std::fs::read_dir(repo().join("docs"))
        .unwrap()
        .map(|e| format!("docs/{}", e.unwrap().file_name().to_string_lossy()))
        .filter(|f| f.ends_with(".md") && !SOURCES.contains(&f.as_str()))
        .collect();
    docs.sort();
    files.extend(docs);
    files
}

/// A document with its whitespace runs made one space, and the line of each byte.
struct Text {
    text: String,
    lines: Vec<usize>,
}

fn normalised(raw: &str) -> Text {
    let (mut text, mut lines, mut line, mut space) = (String::new(), Vec::new(), 1, false);
    for c in raw.chars() {
        if c.is_whitespace() {
            space = true;
        } else {
            if space && !text.is_empty() {
                text.push(' ');
                lines.push(line);
            }
            space = false;
            let mut buf = [0; 4];
            for _ in 0..c.encode_utf8(&mut buf).len() {
                lines.push(line);
            }
            text.push(c);
        }
        line += usize::from(c == '\n');
    }
    Text { text, lines }
}

/// One figure: its byte range in the normalised text and the number as written.
#[derive(Debug)]
struct Figure {
    start: usize,
    end: usize,
    number: String,
}

fn is_word(b: u8) -> bool {
    b.is_ascii_alphanumeric() || b == b'_'
}

/// Every figure of a normalised text.
fn figures(text: &str) -> Vec<Figure> {
    let bytes = text.as_bytes();
    let mut found = Vec::new();
    let mut i = 0;
    while i < bytes.len() {
        let starts_number = bytes[i].is_ascii_digit()
            && (i == 0 || !(is_word(bytes[i - 1]) || bytes[i - 1] == b'.' || bytes[i - 1] == b','));
        let starts_word = bytes[i].is_ascii_lowercase()
            && (i == 0 || !is_word(bytes[i - 1]))
            && WORDS.iter().find(|w| text[i..].starts_with(*w)).is_some_and(|w| {
                let rest = &text[i + w.len()..];
                !rest.as_bytes().first().copied().is_some_and(is_word)
                    && (*w == "twice" || rest.starts_with(" times"))
            });
        if starts_word {
            let word = WORDS.iter().find(|w| text[i..].starts_with(*w)).unwrap();
            found.push(Figure { start: i, end: i + word.len(), number: word.to_string() });
            i += word.len();
            continue;
        }
        if !starts_number {
            i += 1;
            continue;
        }
        let mut j = i;
        while j < bytes.len() && (bytes[j].is_ascii_digit() || bytes[j] == b'.' || bytes[j] == b',')
        {
            j += 1;
        }
        // A trailing full stop or comma ends the sentence, not the number.
        let mut end = j;
        while end > i && (bytes[end - 1] == b'.' || bytes[end - 1] == b',') {
            end -= 1;
        }
        let number = text[i..end].to_string();
        let unit_at = |at: usize| -> Option<usize> {
            UNITS.iter().find_map(|u| {
                let after = at + u.len();
                let ends = after >= bytes.len() || !is_word(bytes[after]) || *u == "%";
                (text[at..].starts_with(u) && ends).then_some(after)
            })
        };
        let unit_end = if end < bytes.len()
            && bytes[end] == b'x'
            && !bytes.get(end + 1).copied().is_some_and(is_word)
        {
            Some(end + 1)
        } else {
            unit_at(end)
                .or_else(|| (bytes.get(end) == Some(&b' ')).then(|| unit_at(end + 1)).flatten())
        };
        if let Some(unit_end) = unit_end {
            found.push(Figure { start: i, end: unit_end, number });
        }
        i = j.max(i + 1);
    }
    found
}

/// Whether `phrase` occurs in `text` around `figure`.
fn covers(text: &str, phrase: &str, figure: &Figure) -> bool {
    text.match_indices(phrase).any(|(at, _)| at <= figure.start && figure.end <= at + phrase.len())
}

/// The byte ranges of the `measured` fences of a normalised text, after checking each names
/// an existing tool.
fn fences(file: &str, text: &str) -> Vec<(usize, usize)> {
    const OPEN: &str = "<!-- measured: ";
    const CLOSE: &str = "<!-- /measured -->";
    let mut ranges = Vec::new();
    let mut from = 0;
    while let Some(at) = text[from..].find(OPEN).map(|a| a + from) {
        assert!(
            RECORDS.contains(&file),
            "{file}: a measured fence outside the RECORDS of tests/docs.rs"
        );
        let tool = text[at + OPEN.len()..].split_whitespace().next().unwrap_or("");
        assert!(
            tool == "trigrasp" || repo().join(tool).exists(),
            "{file}: the measured fence names {tool:?}, neither a trigrasp command nor a file"
        );
        let close = text[at..].find(CLOSE).map(|c| c + at).unwrap_or_else(|| {
            panic!("{file}: a measured fence without its {CLOSE}");
        });
        ranges.push((at, close + CLOSE.len()));
        from = close + CLOSE.len();
    }
    ranges
}

fn benchmarks() -> serde_json::Value {
    let text = std::fs::read_to_string(repo().join("docs/benchmarks.json")).unwrap();
    serde_json::from_str(&text).expect("docs/benchmarks.json is JSON")
}

fn json_number(json: &serde_json::Value, pointer: &str) -> f64 {
    json.pointer(pointer)
        .and_then(serde_json::Value::as_f64)
        .unwrap_or_else(|| panic!("docs/benchmarks.json has no number at {pointer}"))
}

/// `value` written with as many decimals as `figure` has.
fn rounded_like(value: f64, figure: &str) -> String {
    let decimals = figure.split_once('.').map_or(0, |(_, d)| d.len());
    format!("{value:.decimals$}")
}

/// The figures of one document that no rule allows, as `file:line: figure (context)`.
fn unexplained(file: &str, raw: &str) -> Vec<String> {
    let Text { text, lines } = normalised(raw);
    let fenced = fences(file, &text);
    figures(&text)
        .into_iter()
        .filter(|f| !fenced.iter().any(|&(a, b)| a <= f.start && f.end <= b))
        .filter(|f| {
            !CHECKED
                .iter()
                .any(|c| c.file == file && c.figure == f.number && covers(&text, c.phrase, f))
        })
        .filter(|f| !DESIGN.iter().any(|&(d, phrase, _)| d == file && covers(&text, phrase, f)))
        .map(|f| {
            let mut from = f.start.saturating_sub(40);
            while !text.is_char_boundary(from) {
                from -= 1;
            }
            let mut to = (f.end + 20).min(text.len());
            while !text.is_char_boundary(to) {
                to += 1;
            }
            format!(
                "{file}:{}: {:?} (...{}...)",
                lines[f.start],
                &text[f.start..f.end],
                &text[from..to]
            )
        })
        .collect()
}

#[test]
fn every_figure_outside_the_measurements_links_to_them_or_is_checked() {
    let mut problems = Vec::new();
    for file in scanned() {
        let raw = std::fs::read_to_string(repo().join(&file)).unwrap();
        problems.extend(unexplained(&file, &raw));
    }
    assert!(
        problems.is_empty(),
        "figures quoted outside docs/benchmarks.md and docs/accuracy.md: link to those documents \
         instead, or add the figure to CHECKED (checked against docs/benchmarks.json or the model \
         card) or DESIGN (a default or a limit) in tests/docs.rs:\n{}",
        problems.join("\n")
    );
}

#[test]
fn checked_figures_equal_the_benchmarks_and_the_model_card() {
    let json = benchmarks();
    let card = std::fs::read_to_string(repo().join("weights/gnac-mbv2.md")).unwrap();
    for c in CHECKED {
        let doc = normalised(&std::fs::read_to_string(repo().join(c.file)).unwrap()).text;
        assert!(
            doc.contains(c.phrase),
            "{}: no longer says {:?}: update tests/docs.rs",
            c.file,
            c.phrase
        );
        assert!(
            c.phrase.contains(c.figure),
            "the phrase {:?} does not hold {:?}",
            c.phrase,
            c.figure
        );
        let source = match c.source {
            Source::Json(pointer) => rounded_like(json_number(&json, pointer), c.figure),
            Source::Ratio(a, b) => {
                rounded_like(json_number(&json, a) / json_number(&json, b), c.figure)
            }
            Source::Card(needle) => {
                assert!(card.contains(needle), "weights/gnac-mbv2.md no longer says {needle:?}");
                assert!(
                    needle.contains(c.figure),
                    "the card's {needle:?} does not hold {:?}",
                    c.figure
                );
                c.figure.to_string()
            }
        };
        assert_eq!(
            source, c.figure,
            "{}: {:?} quotes {} where the source says {source}",
            c.file, c.phrase, c.figure
        );
    }
}

#[test]
fn every_design_entry_still_matches_a_figure() {
    for &(file, phrase, why) in DESIGN {
        let text = normalised(&std::fs::read_to_string(repo().join(file)).unwrap()).text;
        let matched = figures(&text).iter().any(|f| covers(&text, phrase, f));
        assert!(matched, "{file}: no figure in {phrase:?} ({why}) any more: remove it from DESIGN");
    }
}

#[test]
fn the_scanner_finds_figures_and_only_figures() {
    let numbers = |text: &str| -> Vec<String> {
        figures(text).into_iter().map(|f| text[f.start..f.end].to_string()).collect()
    };
    assert_eq!(
        numbers(
            "about 46 requests/s (p50 21 ms), 1.6x, 81x slower, 92.31% IW, 30 times, 83.5 min."
        ),
        ["46 requests/s", "21 ms", "1.6x", "81x", "92.31%", "30 times", "83.5 min"]
    );
    assert_eq!(numbers("three times as fast, twice as far"), ["three", "twice"]);
    // Shapes, versions, names and plain counts are not figures.
    assert!(numbers("a 3x3 conv, 320x320, F(4x4, p50, v1.2.3 of 2 cores, 4 x 4 tiles, 10 mins")
        .is_empty());
}

#[test]
fn the_scanned_documents_exist() {
    for file in
        scanned().iter().chain(RECORDS.iter().map(|r| r.to_string()).collect::<Vec<_>>().iter())
    {
        assert!(Path::new(&repo().join(file)).is_file(), "{file} is gone: update tests/docs.rs");
    }
}
