//! ARCHITECTURE.md and docs/code-map.md stay true to the tree: every file or folder they name
//! in backticks exists.
//! A name resolves when some path of the repository is it or ends with it (`plan.rs` under the
//! folder the sentence is about, `backend/reference/` from `src/`); `*` and `<name>` stand for
//! any part of one path segment (`shaders/<op>.wgsl`, `tests/golden/*`). Routes (`/v1/...`),
//! URLs and bare extensions are not paths.

use std::path::Path;

/// Names in backticks that look like paths but are not files of the repository, each with why.
const NOT_FILES: &[(&str, &str)] = &[
    ("openapi.json", "the service's route GET /openapi.json, made from the code"),
    (
        "docs/benchmarks-gpu.md",
        "what bench/gpu writes on a GPU host; no GPU run has written it yet",
    ),
];

/// Every path of the repository below `root` (folders with a trailing `/`), relative to it,
/// without what git ignores for builds and environments.
fn repository_paths(root: &Path) -> Vec<String> {
    const SKIP: &[&str] = &["target", ".git", ".venv", "node_modules", "__pycache__", "runs"];
    let mut out = Vec::new();
    let mut stack = vec![root.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap().flatten() {
            let path = entry.path();
            let name = entry.file_name().to_string_lossy().into_owned();
            if SKIP.contains(&name.as_str()) || name.starts_with(".venv") {
                continue;
            }
            let rel = path.strip_prefix(root).unwrap().to_string_lossy().into_owned();
            if path.is_dir() {
                out.push(format!("{rel}/"));
                stack.push(path);
            } else {
                out.push(rel);
            }
        }
    }
    out
}

/// Whether `segment` of a repository path matches `pattern` (with `*` and `<name>` wildcards).
fn segment_matches(pattern: &str, segment: &str) -> bool {
    // `<name>` is a wildcard like `*`.
    let mut glob = String::new();
    let mut in_angle = false;
    for c in pattern.chars() {
        match c {
            '<' => in_angle = true,
            '>' if in_angle => {
                in_angle = false;
                glob.push('*');
            }
            _ if in_angle => {}
            _ => glob.push(c),
        }
    }
    let parts: Vec<&str> = glob.split('*').collect();
    if parts.len() == 1 {
        return glob == segment;
    }
    let (first, last) = (parts[0], parts[parts.len() - 1]);
    if !segment.starts_with(first) || !segment[first.len()..].ends_with(last) {
        return false;
    }
    let mut rest = &segment[first.len()..segment.len() - last.len()];
    for middle in &parts[1..parts.len() - 1] {
        match rest.find(middle) {
            Some(i) => rest = &rest[i + middle.len()..],
            None => return false,
        }
    }
    true
}

/// Whether the repository has a path that is `name` or ends with it, segment by segment.
fn resolves(name: &str, paths: &[String]) -> bool {
    let is_dir = name.ends_with('/');
    let wanted: Vec<&str> = name.trim_end_matches('/').split('/').collect();
    paths.iter().any(|p| {
        // A name with a trailing `/` is a folder; one without may be either.
        if is_dir && !p.ends_with('/') {
            return false;
        }
        let segments: Vec<&str> = p.trim_end_matches('/').split('/').collect();
        segments.len() >= wanted.len()
            && wanted
                .iter()
                .rev()
                .zip(segments.iter().rev())
                .all(|(pattern, segment)| segment_matches(pattern, segment))
    })
}

/// The backticked names of `text` that look like paths.
fn path_names(text: &str) -> Vec<String> {
    const EXTENSIONS: &[&str] =
        &[".rs", ".md", ".py", ".wgsl", ".sh", ".json", ".toml", ".yaml", ".proto", ".txt"];
    let mut names = Vec::new();
    for (i, chunk) in text.split('`').enumerate() {
        let name = chunk.trim();
        let looks_like_a_path = name.contains('/') || EXTENSIONS.iter().any(|e| name.ends_with(e));
        if i % 2 == 0
            || !looks_like_a_path
            || name.contains(char::is_whitespace)
            || name.starts_with('/')
            || name.starts_with('.') && !name.contains('/')
            || name.contains("://")
            || name.contains("->")
            || name.contains('|')
            || name.contains("::")
            || name.contains('(')
            || name.contains('=')
        {
            continue;
        }
        names.push(name.to_string());
    }
    names.sort();
    names.dedup();
    names
}

/// The maps whose paths are checked, each with the fewest path names a working scan finds.
const MAPS: &[(&str, usize)] = &[("ARCHITECTURE.md", 40), ("docs/code-map.md", 100)];

#[test]
fn every_path_architecture_md_names_exists() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let paths = repository_paths(root);
    let mut all_text = String::new();
    for (map, fewest) in MAPS {
        let text = std::fs::read_to_string(root.join(map)).unwrap();
        let names = path_names(&text);
        assert!(
            names.len() > *fewest,
            "{map}: only {} path names found: the scan is broken",
            names.len()
        );
        let missing: Vec<&String> = names
            .iter()
            .filter(|n| !NOT_FILES.iter().any(|(f, _)| f == n) && !resolves(n, &paths))
            .collect();
        assert!(missing.is_empty(), "{map} names paths that do not exist: {missing:#?}");
        all_text.push_str(&text);
    }
    for (name, _) in NOT_FILES {
        assert!(all_text.contains(&format!("`{name}`")), "NOT_FILES entry {name} no longer named");
    }
}

#[test]
fn the_path_matcher_finds_real_paths_and_refuses_made_up_ones() {
    let paths: Vec<String> =
        ["src/", "src/backend/", "src/backend/plan.rs", "shaders/", "shaders/conv2d.wgsl"]
            .iter()
            .map(|s| s.to_string())
            .collect();
    assert!(resolves("plan.rs", &paths));
    assert!(resolves("backend/plan.rs", &paths));
    assert!(resolves("backend/", &paths));
    assert!(resolves("shaders/<op>.wgsl", &paths));
    assert!(resolves("shaders/*.wgsl", &paths));
    assert!(!resolves("backend/gone.rs", &paths));
    assert!(!resolves("native/plan.rs", &paths));
    assert!(!resolves("plan.rs/", &paths), "a file is not a folder");
    assert!(resolves("src/backend", &paths), "a folder named without its slash");
    assert_eq!(
        path_names("see `src/a.rs`, `GET /v1/x`, `x -> y`, `.json`, `a b/c` and `docs/`"),
        ["docs/", "src/a.rs"]
    );
}
