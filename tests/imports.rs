//! The module graph of `src/` has no circles and no arrow up the layers (ARCHITECTURE.md).
//!
//! Each file of `src/` is a module; an arrow A -> B is a path in A (a `use` tree, or a
//! `crate::`/`super::`/`self::` path in its code) that names B or an item of B. Arrows
//! between a module and its own ancestors are the tree itself (a `mod.rs` declaring its
//! children, a child naming an item its parent defines) and do not count; a path through a
//! parent's `pub use` of a child is followed to that child. Test code (`#[cfg(test)]` items)
//! is left out: tests may reach across. Layers: the crate's top-level modules in the order of
//! [`LAYERS`], and the rooms of the folders in [`ROOMS`]; an arrow from a module to a later
//! layer (or room) points up and fails the test.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// The crate's layers, lowest first; modules of one entry may use each other (no circles).
const LAYERS: &[&[&str]] = &[
    &["tensor", "line_alloc"],
    &["ops"],
    &["model"],
    &["backend"],
    &["grasp"],
    &["eval"],
    &["api"],
    &["args", "server", "bench", "cli", "main"],
];

/// Folders whose sub-folders are rooms in a fixed order, lowest first: a room uses only the
/// rooms before it (and its own modules). Modules at the folder's top level (its `mod.rs`
/// and files beside the rooms) may use every room.
const ROOMS: &[(&str, &[&str])] =
    &[("backend::native", &["runtime", "kernels", "channels_last", "layers", "planner"])];

/// A file module: its path in the crate (`backend::native::planner::plan`) and where it is.
#[derive(Clone, Debug)]
struct Module {
    path: Vec<String>,
    file: String,
}

/// One arrow of the graph, with the line that makes it.
#[derive(Clone, Debug)]
struct Arrow {
    from: usize,
    to: usize,
    line: usize,
}

/// The source with comments blanked and string and char literals emptied, lines kept.
fn strip_comments_and_strings(source: &str) -> String {
    let bytes: Vec<char> = source.chars().collect();
    let mut out = String::with_capacity(source.len());
    let mut i = 0;
    let keep_newlines = |text: &[char], out: &mut String| {
        for &c in text {
            if c == '\n' {
                out.push('\n');
            }
        }
    };
    while i < bytes.len() {
        let c = bytes[i];
        let next = bytes.get(i + 1).copied();
        if c == '/' && next == Some('/') {
            while i < bytes.len() && bytes[i] != '\n' {
                i += 1;
            }
        } else if c == '/' && next == Some('*') {
            let start = i;
            let mut depth = 0;
            while i < bytes.len() {
                if bytes[i] == '/' && bytes.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if bytes[i] == '*' && bytes.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                    if depth == 0 {
                        break;
                    }
                } else {
                    i += 1;
                }
            }
            keep_newlines(&bytes[start..i.min(bytes.len())], &mut out);
        } else if c == 'r' && (next == Some('"') || next == Some('#')) && !ident_before(&bytes, i) {
            // raw string r"..." or r#"..."#
            let mut j = i + 1;
            let mut hashes = 0;
            while bytes.get(j) == Some(&'#') {
                hashes += 1;
                j += 1;
            }
            if bytes.get(j) != Some(&'"') {
                out.push(c);
                i += 1;
                continue;
            }
            let start = i;
            j += 1;
            'raw: while j < bytes.len() {
                if bytes[j] == '"' && (0..hashes).all(|h| bytes.get(j + 1 + h) == Some(&'#')) {
                    j += 1 + hashes;
                    break 'raw;
                }
                j += 1;
            }
            keep_newlines(&bytes[start..j.min(bytes.len())], &mut out);
            out.push_str("\"\"");
            i = j;
        } else if c == '"' {
            let start = i;
            i += 1;
            while i < bytes.len() && bytes[i] != '"' {
                if bytes[i] == '\\' {
                    i += 1;
                }
                i += 1;
            }
            i += 1;
            keep_newlines(&bytes[start..i.min(bytes.len())], &mut out);
            out.push_str("\"\"");
        } else if c == '\'' {
            // a char literal ('a', '\n', '\u{..}') or a lifetime ('a)
            if next == Some('\\') {
                i += 2;
                while i < bytes.len() && bytes[i] != '\'' {
                    i += 1;
                }
                i += 1;
                out.push_str("' '");
            } else if bytes.get(i + 2) == Some(&'\'') {
                i += 3;
                out.push_str("' '");
            } else {
                out.push(c);
                i += 1;
            }
        } else {
            out.push(c);
            i += 1;
        }
    }
    out
}

fn ident_before(chars: &[char], i: usize) -> bool {
    i > 0 && (chars[i - 1].is_alphanumeric() || chars[i - 1] == '_')
}

/// A token of the stripped source: an identifier or a punctuation mark, with its line.
#[derive(Clone, Debug, PartialEq)]
enum Token {
    Ident(String),
    Path,
    Punct(char),
}

fn tokens(code: &str) -> Vec<(Token, usize)> {
    let chars: Vec<char> = code.chars().collect();
    let mut out = Vec::new();
    let mut line = 1;
    let mut i = 0;
    while i < chars.len() {
        let c = chars[i];
        if c == '\n' {
            line += 1;
            i += 1;
        } else if c.is_whitespace() {
            i += 1;
        } else if c.is_alphabetic() || c == '_' {
            let start = i;
            while i < chars.len() && (chars[i].is_alphanumeric() || chars[i] == '_') {
                i += 1;
            }
            let word: String = chars[start..i].iter().collect();
            out.push((Token::Ident(word), line));
        } else if c == ':' && chars.get(i + 1) == Some(&':') {
            out.push((Token::Path, line));
            i += 2;
        } else {
            out.push((Token::Punct(c), line));
            i += 1;
        }
    }
    out
}

/// The tokens without the items marked `#[cfg(test)]` (the attribute and the item after it).
fn without_test_items(tokens: Vec<(Token, usize)>) -> Vec<(Token, usize)> {
    let is = |t: &Token, s: &str| matches!(t, Token::Ident(w) if w == s);
    let mut out = Vec::with_capacity(tokens.len());
    let mut i = 0;
    while i < tokens.len() {
        let cfg_test = i + 6 < tokens.len()
            && tokens[i].0 == Token::Punct('#')
            && tokens[i + 1].0 == Token::Punct('[')
            && is(&tokens[i + 2].0, "cfg")
            && tokens[i + 3].0 == Token::Punct('(')
            && is(&tokens[i + 4].0, "test")
            && tokens[i + 5].0 == Token::Punct(')')
            && tokens[i + 6].0 == Token::Punct(']');
        if !cfg_test {
            out.push(tokens[i].clone());
            i += 1;
            continue;
        }
        // Skip the item: up to a `;` outside braces, or the end of its first brace block.
        i += 7;
        let mut depth = 0;
        while i < tokens.len() {
            match tokens[i].0 {
                Token::Punct('{') => depth += 1,
                Token::Punct('}') => {
                    depth -= 1;
                    if depth == 0 {
                        i += 1;
                        break;
                    }
                }
                Token::Punct(';') if depth == 0 => {
                    i += 1;
                    break;
                }
                _ => {}
            }
            i += 1;
        }
    }
    out
}

/// The paths a `use` tree starting at `tokens[i]` names (each a list of segments, `*` for a
/// glob), and the index after the tree.
fn use_tree(
    tokens: &[(Token, usize)],
    mut i: usize,
    prefix: &[String],
) -> (Vec<Vec<String>>, usize) {
    let mut path = prefix.to_vec();
    let mut out = Vec::new();
    loop {
        match tokens.get(i).map(|t| &t.0) {
            Some(Token::Ident(word)) => {
                path.push(word.clone());
                i += 1;
                if let Some(Token::Ident(kw)) = tokens.get(i).map(|t| &t.0) {
                    if kw == "as" {
                        i += 2; // `as name`
                    }
                }
            }
            Some(Token::Path) => i += 1,
            Some(Token::Punct('*')) => {
                path.push("*".into());
                i += 1;
            }
            Some(Token::Punct('{')) => {
                i += 1;
                loop {
                    match tokens.get(i).map(|t| &t.0) {
                        Some(Token::Punct('}')) => {
                            i += 1;
                            break;
                        }
                        Some(Token::Punct(',')) => i += 1,
                        None => break,
                        _ => {
                            let (paths, next) = use_tree(tokens, i, &path);
                            out.extend(paths);
                            i = next;
                        }
                    }
                }
                return (out, i);
            }
            _ => {
                if path.len() > prefix.len() {
                    out.push(path);
                }
                return (out, i);
            }
        }
    }
}

/// Every path the module's code names: `use` trees (with whether they are `pub use`) and
/// `crate::` / `super::` / `self::` paths elsewhere; with the line of each.
fn named_paths(tokens: &[(Token, usize)]) -> Vec<(Vec<String>, usize, bool)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < tokens.len() {
        let (token, line) = &tokens[i];
        match token {
            Token::Ident(word) if word == "use" => {
                let public = i > 0
                    && (matches!(&tokens[i - 1].0, Token::Ident(w) if w == "pub")
                        || tokens[i - 1].0 == Token::Punct(')'));
                let (paths, next) = use_tree(tokens, i + 1, &[]);
                out.extend(paths.into_iter().map(|p| (p, *line, public)));
                i = next;
            }
            Token::Ident(word)
                if (word == "crate" || word == "super" || word == "self" || word == "trigrasp")
                    && tokens.get(i + 1).map(|t| &t.0) == Some(&Token::Path)
                    && !(i > 0 && tokens[i - 1].0 == Token::Path) =>
            {
                let mut path = vec![word.clone()];
                let mut j = i + 1;
                while tokens.get(j).map(|t| &t.0) == Some(&Token::Path) {
                    match tokens.get(j + 1).map(|t| &t.0) {
                        Some(Token::Ident(next)) => {
                            path.push(next.clone());
                            j += 2;
                        }
                        _ => break,
                    }
                }
                out.push((path, *line, false));
                i = j;
            }
            _ => i += 1,
        }
    }
    out
}

/// Every `.rs` file below `dir`, sorted.
fn rust_files(dir: &Path) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(dir) = stack.pop() {
        for entry in std::fs::read_dir(&dir).unwrap().flatten() {
            let path = entry.path();
            if path.is_dir() {
                stack.push(path);
            } else if path.extension().is_some_and(|e| e == "rs") {
                out.push(path);
            }
        }
    }
    out.sort();
    out
}

/// The module graph of `src/`.
struct Graph {
    modules: Vec<Module>,
    arrows: Vec<Arrow>,
}

impl Graph {
    fn read(src: &Path) -> Graph {
        let mut modules = Vec::new();
        let mut sources = Vec::new();
        for file in rust_files(src) {
            let rel = file.strip_prefix(src).unwrap().to_string_lossy().replace('\\', "/");
            let mut path: Vec<String> =
                rel.trim_end_matches(".rs").split('/').map(String::from).collect();
            if path.last().is_some_and(|s| s == "mod") || rel == "lib.rs" {
                path.pop();
            }
            if rel == "lib.rs" {
                path.clear();
            }
            let code = strip_comments_and_strings(&std::fs::read_to_string(&file).unwrap());
            sources.push(without_test_items(tokens(&code)));
            modules.push(Module { path, file: format!("src/{rel}") });
        }
        // Test-only file modules (`#[cfg(test)] mod name;`) are test code.
        let test_only: BTreeSet<Vec<String>> = modules
            .iter()
            .zip(&sources)
            .flat_map(|(module, _)| {
                let raw =
                    std::fs::read_to_string(src.parent().unwrap().join(&module.file)).unwrap();
                let code = strip_comments_and_strings(&raw);
                let all = tokens(&code);
                let kept = without_test_items(all.clone());
                declared_modules(&all)
                    .into_iter()
                    .filter(|m| !declared_modules(&kept).contains(m))
                    .map(|m| [module.path.clone(), vec![m]].concat())
                    .collect::<Vec<_>>()
            })
            .collect();
        let index: BTreeMap<Vec<String>, usize> =
            modules.iter().enumerate().map(|(i, m)| (m.path.clone(), i)).collect();
        // Each module's `pub use` re-exports: name -> absolute path.
        let mut reexports: Vec<BTreeMap<String, Vec<String>>> =
            vec![BTreeMap::new(); modules.len()];
        for (m, tokens) in sources.iter().enumerate() {
            for (path, _, public) in named_paths(tokens) {
                if public && path.last().is_some_and(|s| s != "*") {
                    if let Some(abs) = absolute(&modules[m], &path, &index) {
                        reexports[m].insert(path.last().unwrap().clone(), abs);
                    }
                }
            }
        }
        let mut arrows = Vec::new();
        for (m, tokens) in sources.iter().enumerate() {
            if test_only.contains(&modules[m].path) {
                continue;
            }
            for (path, line, _) in named_paths(tokens) {
                let Some(abs) = absolute(&modules[m], &path, &index) else { continue };
                let Some(to) = resolve(&abs, &index, &reexports) else { continue };
                let (a, b) = (&modules[m].path, &modules[to].path);
                if to == m || b.starts_with(a) || a.starts_with(b) || test_only.contains(b) {
                    continue;
                }
                arrows.push(Arrow { from: m, to, line });
            }
        }
        Graph { modules, arrows }
    }

    /// The strongly connected components with more than one module (Tarjan).
    fn circles(&self) -> Vec<Vec<usize>> {
        let n = self.modules.len();
        let mut next: Vec<Vec<usize>> = vec![Vec::new(); n];
        for arrow in &self.arrows {
            next[arrow.from].push(arrow.to);
        }
        struct State {
            index: Vec<Option<usize>>,
            low: Vec<usize>,
            on_stack: Vec<bool>,
            stack: Vec<usize>,
            counter: usize,
            out: Vec<Vec<usize>>,
        }
        fn visit(v: usize, next: &[Vec<usize>], s: &mut State) {
            s.index[v] = Some(s.counter);
            s.low[v] = s.counter;
            s.counter += 1;
            s.stack.push(v);
            s.on_stack[v] = true;
            for &w in &next[v] {
                match s.index[w] {
                    None => {
                        visit(w, next, s);
                        s.low[v] = s.low[v].min(s.low[w]);
                    }
                    Some(iw) if s.on_stack[w] => s.low[v] = s.low[v].min(iw),
                    _ => {}
                }
            }
            if Some(s.low[v]) == s.index[v] {
                let mut component = Vec::new();
                loop {
                    let w = s.stack.pop().unwrap();
                    s.on_stack[w] = false;
                    component.push(w);
                    if w == v {
                        break;
                    }
                }
                if component.len() > 1 {
                    component.sort();
                    s.out.push(component);
                }
            }
        }
        let mut state = State {
            index: vec![None; n],
            low: vec![0; n],
            on_stack: vec![false; n],
            stack: Vec::new(),
            counter: 0,
            out: Vec::new(),
        };
        for v in 0..n {
            if state.index[v].is_none() {
                visit(v, &next, &mut state);
            }
        }
        state.out
    }

    fn describe(&self, arrow: &Arrow) -> String {
        format!(
            "{} -> {} ({}:{})",
            self.modules[arrow.from].path.join("::"),
            self.modules[arrow.to].path.join("::"),
            self.modules[arrow.from].file,
            arrow.line
        )
    }
}

/// The names of `mod name;` / `mod name {` declarations among the tokens.
fn declared_modules(tokens: &[(Token, usize)]) -> Vec<String> {
    let mut out = Vec::new();
    for window in tokens.windows(3) {
        if let (Token::Ident(kw), Token::Ident(name), Token::Punct(';')) =
            (&window[0].0, &window[1].0, &window[2].0)
        {
            if kw == "mod" {
                out.push(name.clone());
            }
        }
    }
    out
}

/// `path` as named in `module`, made absolute from the crate root; `None` for external crates.
fn absolute(
    module: &Module,
    path: &[String],
    index: &BTreeMap<Vec<String>, usize>,
) -> Option<Vec<String>> {
    let mut base: Vec<String>;
    let mut rest = path;
    match path.first().map(String::as_str) {
        Some("crate") | Some("trigrasp") => {
            base = Vec::new();
            rest = &path[1..];
        }
        Some("self") => {
            base = module.path.clone();
            rest = &path[1..];
        }
        Some("super") => {
            base = module.path.clone();
            while rest.first().is_some_and(|s| s == "super") {
                base.pop();
                rest = &rest[1..];
            }
        }
        Some(first) => {
            // A child module of this one (2018 paths), else an external crate or std.
            let child = [module.path.clone(), vec![first.to_string()]].concat();
            if !index.contains_key(&child) {
                return None;
            }
            base = module.path.clone();
        }
        None => return None,
    }
    base.extend(rest.iter().cloned());
    Some(base)
}

/// The file module an absolute path lands in: its longest module prefix, following `pub use`
/// re-exports of the item after it.
fn resolve(
    path: &[String],
    index: &BTreeMap<Vec<String>, usize>,
    reexports: &[BTreeMap<String, Vec<String>>],
) -> Option<usize> {
    let mut path = path.to_vec();
    for _ in 0..8 {
        let (len, module) =
            (0..=path.len()).rev().find_map(|len| index.get(&path[..len]).map(|&m| (len, m)))?;
        match path.get(len).and_then(|item| reexports[module].get(item)) {
            Some(target) if target.as_slice() != path.as_slice() => {
                let mut next = target.clone();
                next.extend(path[len + 1..].iter().cloned());
                path = next;
            }
            _ => return Some(module),
        }
    }
    None
}

/// The layer of a module: its index in [`LAYERS`] (the crate root has none).
fn layer(path: &[String]) -> Option<usize> {
    let top = path.first()?;
    LAYERS.iter().position(|names| names.contains(&top.as_str()))
}

/// The room of a module within a [`ROOMS`] folder: (folder, index of its room).
fn room(path: &[String]) -> Option<(usize, usize)> {
    ROOMS.iter().enumerate().find_map(|(f, (folder, rooms))| {
        let folder: Vec<&str> = folder.split("::").collect();
        let inside = path.len() > folder.len() && path.iter().zip(&folder).all(|(a, b)| a == b);
        let name = path.get(folder.len())?;
        let r = rooms.iter().position(|r| r == name)?;
        inside.then_some((f, r))
    })
}

fn graph() -> Graph {
    Graph::read(&Path::new(env!("CARGO_MANIFEST_DIR")).join("src"))
}

#[test]
fn the_parser_reads_use_trees_and_paths() {
    let code = strip_comments_and_strings(
        "use super::{a::B, c};\n// use crate::x;\nlet s = \"crate::y\";\npub use crate::d::{e::{F, G as H}, *};\nfn f() { crate::k::m(); }\n#[cfg(test)]\nmod tests { use crate::z; }\n",
    );
    let paths: Vec<(String, usize, bool)> = named_paths(&without_test_items(tokens(&code)))
        .into_iter()
        .map(|(p, line, public)| (p.join("::"), line, public))
        .collect();
    let expect = [
        ("super::a::B", 1, false),
        ("super::c", 1, false),
        ("crate::d::e::F", 4, true),
        ("crate::d::e::G", 4, true),
        ("crate::d::*", 4, true),
        ("crate::k::m", 5, false),
    ];
    let expect: Vec<(String, usize, bool)> =
        expect.iter().map(|(p, l, b)| (p.to_string(), *l, *b)).collect();
    assert_eq!(paths, expect);
}

#[test]
fn the_graph_sees_the_known_arrows() {
    // A check of the checker: arrows that the code certainly has must be found, so an empty
    // list of circles means something.
    let graph = graph();
    let arrows: BTreeSet<(String, String)> = graph
        .arrows
        .iter()
        .map(|a| (graph.modules[a.from].path.join("::"), graph.modules[a.to].path.join("::")))
        .collect();
    assert!(graph.modules.len() > 100, "{} modules", graph.modules.len());
    assert!(graph.arrows.len() > 300, "{} arrows", graph.arrows.len());
    let known = [
        ("grasp::detector", "backend::engine"),
        ("server::worker", "grasp::detector"),
        ("backend::native::planner::plan", "backend::native::layers::block"),
        ("backend::native::layers::conv", "backend::native::kernels::epilogue"),
        ("backend::native::channels_last::conv", "backend::native::runtime::tasks"),
    ];
    for (from, to) in known {
        assert!(
            arrows.contains(&(from.to_string(), to.to_string())),
            "the arrow {from} -> {to} was not found"
        );
    }
}

#[test]
fn src_has_no_import_circles() {
    let graph = graph();
    let circles = graph.circles();
    let mut report = String::new();
    for circle in &circles {
        let members: BTreeSet<usize> = circle.iter().copied().collect();
        let names: Vec<String> = circle.iter().map(|&m| graph.modules[m].path.join("::")).collect();
        report.push_str(&format!("circle of {}: {}\n", circle.len(), names.join(", ")));
        for arrow in &graph.arrows {
            if members.contains(&arrow.from) && members.contains(&arrow.to) {
                report.push_str(&format!("  {}\n", graph.describe(arrow)));
            }
        }
    }
    assert!(circles.is_empty(), "import circles in src/:\n{report}");
}

#[test]
fn no_import_points_up_the_layers() {
    let graph = graph();
    // Every layer and room named must exist, or the check of its arrows would pass vacuously.
    for names in LAYERS {
        for name in *names {
            assert!(
                graph.modules.iter().any(|m| m.path.first().map(String::as_str) == Some(name)),
                "layer {name} has no module"
            );
        }
    }
    for (folder, rooms) in ROOMS {
        for name in *rooms {
            let path = format!("{folder}::{name}");
            assert!(
                graph.modules.iter().any(|m| m.path.join("::") == path),
                "room {path} has no module"
            );
        }
    }
    let mut up = Vec::new();
    for arrow in &graph.arrows {
        let (from, to) = (&graph.modules[arrow.from].path, &graph.modules[arrow.to].path);
        if let (Some(a), Some(b)) = (layer(from), layer(to)) {
            if b > a {
                up.push(graph.describe(arrow));
            }
        }
        if let (Some((fa, ra)), Some((fb, rb))) = (room(from), room(to)) {
            if fa == fb && rb > ra {
                up.push(format!("{} (room)", graph.describe(arrow)));
            }
        }
    }
    assert!(up.is_empty(), "imports up the layers:\n{}", up.join("\n"));
}

/// `cargo test --test imports print_arrows -- --ignored --nocapture` lists the arrows between
/// the modules below the module path in `TRIGRASP_IMPORTS_UNDER` (default: all of them).
#[test]
#[ignore = "a listing for people, not a check"]
fn print_arrows() {
    let graph = graph();
    let under = std::env::var("TRIGRASP_IMPORTS_UNDER").unwrap_or_default();
    let mut lines = BTreeSet::new();
    for arrow in &graph.arrows {
        let (from, to) =
            (graph.modules[arrow.from].path.join("::"), graph.modules[arrow.to].path.join("::"));
        if from.starts_with(&under) && to.starts_with(&under) {
            lines.insert(format!("{from} -> {to}"));
        }
    }
    for line in lines {
        println!("{line}");
    }
}
