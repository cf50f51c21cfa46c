//! No import cycle between the files of one module (ARCHITECTURE.md: "no file imports a sibling that imports
//! it back").
//!
//! Reads the crate's own sources. Every path a file names that starts with `crate::`, `super::` or `self::` (in
//! `use` trees and in code) is resolved to a module; a path from the file of module `p::a` (`p/a.rs` or
//! `p/a/mod.rs`) into module `p::b` (or anything inside it) is an edge `a → b` among the files of `p`. Any cycle
//! among them fails the test, naming the files that make each edge. Test code (`#[cfg(test)]` modules, inline or
//! in their own file) is left out: a test may build its input with a sibling. A path through a re-export
//! (`crate::convert::TopicMap`) counts as a path to the module that re-exports it.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;

/// A module path below the crate root (`["convert", "mapping", "worker"]`).
type ModPath = Vec<String>;

#[derive(Debug, Clone, PartialEq, Eq)]
enum Tok {
    Ident(String),
    /// `::`
    PathSep,
    Punct(char),
}

/// Tokens of Rust source with comments, string, char and byte literals left out.
fn tokens(src: &str) -> Vec<Tok> {
    let c: Vec<char> = src.chars().collect();
    let mut out = Vec::new();
    let mut i = 0;
    // Skips a string body from the opening quote at `i` (with `hashes` for raw strings); returns the index after.
    let skip_string = |mut i: usize, raw: bool, hashes: usize| -> usize {
        i += 1;
        while i < c.len() {
            if !raw && c[i] == '\\' {
                i += 2;
                continue;
            }
            if c[i] == '"' && (0..hashes).all(|h| c.get(i + 1 + h) == Some(&'#')) {
                return i + 1 + hashes;
            }
            i += 1;
        }
        i
    };
    while i < c.len() {
        let ch = c[i];
        if ch == '/' && c.get(i + 1) == Some(&'/') {
            while i < c.len() && c[i] != '\n' {
                i += 1;
            }
        } else if ch == '/' && c.get(i + 1) == Some(&'*') {
            let mut depth = 1;
            i += 2;
            while i < c.len() && depth > 0 {
                if c[i] == '/' && c.get(i + 1) == Some(&'*') {
                    depth += 1;
                    i += 2;
                } else if c[i] == '*' && c.get(i + 1) == Some(&'/') {
                    depth -= 1;
                    i += 2;
                } else {
                    i += 1;
                }
            }
        } else if ch == '"' {
            i = skip_string(i, false, 0);
        } else if ch == '\'' {
            // A char literal ('x', '\n', '\u{..}') or a lifetime / label ('a).
            if c.get(i + 1) == Some(&'\\') {
                i += 2;
                while i < c.len() && c[i] != '\'' {
                    i += 1;
                }
                i += 1;
            } else if c.get(i + 2) == Some(&'\'') {
                i += 3;
            } else {
                i += 1;
            }
        } else if ch.is_alphabetic() || ch == '_' {
            let start = i;
            while i < c.len() && (c[i].is_alphanumeric() || c[i] == '_') {
                i += 1;
            }
            let word: String = c[start..i].iter().collect();
            let prefix = matches!(word.as_str(), "r" | "b" | "br" | "c" | "cr");
            if prefix && (c.get(i) == Some(&'"') || c.get(i) == Some(&'#')) {
                let raw = word.contains('r');
                let mut hashes = 0;
                while c.get(i + hashes) == Some(&'#') {
                    hashes += 1;
                }
                if c.get(i + hashes) == Some(&'"') {
                    i = skip_string(i + hashes, raw, hashes);
                    continue;
                }
                if word == "r" && hashes == 1 {
                    // A raw identifier (r#type).
                    i += 1;
                    continue;
                }
            }
            if word == "b" && c.get(i) == Some(&'\'') {
                // A byte literal: the quote is skipped as a char literal on the next turn.
                continue;
            }
            out.push(Tok::Ident(word));
        } else if ch == ':' && c.get(i + 1) == Some(&':') {
            out.push(Tok::PathSep);
            i += 2;
        } else if ch.is_whitespace() || ch.is_ascii_digit() {
            i += 1;
        } else {
            out.push(Tok::Punct(ch));
            i += 1;
        }
    }
    out
}

/// The tokens of `#[cfg(test)]`.
fn cfg_test() -> [Tok; 7] {
    let ident = |w: &str| Tok::Ident(w.to_owned());
    [
        Tok::Punct('#'),
        Tok::Punct('['),
        ident("cfg"),
        Tok::Punct('('),
        ident("test"),
        Tok::Punct(')'),
        Tok::Punct(']'),
    ]
}

/// The files of `#[cfg(test)] mod x;` declarations in `file` (`#[path = "…"]` taken into account).
fn test_files(file: &Path, src: &str) -> Vec<std::path::PathBuf> {
    let mut out = Vec::new();
    let dir = file.parent().unwrap();
    let stem = file.file_stem().unwrap().to_string_lossy();
    // Children of `x.rs` live in `x/`, those of `mod.rs`, `lib.rs` and `main.rs` beside it.
    let children = if matches!(stem.as_ref(), "mod" | "lib" | "main") {
        dir.to_owned()
    } else {
        dir.join(stem.as_ref())
    };
    let mut rest = src;
    while let Some(at) = rest.find("#[cfg(test)]") {
        rest = &rest[at + "#[cfg(test)]".len()..];
        let mut decl = rest.trim_start();
        let mut path = None;
        if let Some(attr) = decl.strip_prefix("#[path = \"") {
            let end = attr.find('"').unwrap();
            path = Some(dir.join(&attr[..end]));
            decl = attr[end..].trim_start_matches("\"]").trim_start();
        }
        if let Some(d) = decl.strip_prefix("mod ") {
            let name: String = d
                .chars()
                .take_while(|c| c.is_alphanumeric() || *c == '_')
                .collect();
            if d[name.len()..].trim_start().starts_with(';') {
                out.push(path.unwrap_or_else(|| children.join(format!("{name}.rs"))));
                out.push(children.join(&name).join("mod.rs"));
            }
        }
    }
    out
}

/// Every path of a `use` tree starting at `toks[i]` (after `use`), with `prefix` before it; returns the index
/// of the token after the tree.
fn use_tree(toks: &[Tok], mut i: usize, prefix: &[String], out: &mut Vec<Vec<String>>) -> usize {
    let mut path = prefix.to_vec();
    loop {
        match toks.get(i) {
            // `{self, …}`: the prefix itself.
            Some(Tok::Ident(w))
                if w == "self" && !prefix.is_empty() && path.len() == prefix.len() =>
            {
                i += 1;
            }
            Some(Tok::Ident(w)) if w == "as" => {
                // `as name`: the alias is not part of the path.
                i += 2;
                out.push(path);
                return i;
            }
            Some(Tok::Ident(w)) => {
                path.push(w.clone());
                i += 1;
            }
            Some(Tok::PathSep) => i += 1,
            Some(Tok::Punct('{')) => {
                i += 1;
                loop {
                    match toks.get(i) {
                        Some(Tok::Punct('}')) => return i + 1,
                        Some(Tok::Punct(',')) => i += 1,
                        None => return i,
                        _ => i = use_tree(toks, i, &path, out),
                    }
                }
            }
            Some(Tok::Punct('*')) => {
                out.push(path);
                return i + 1;
            }
            _ => {
                out.push(path);
                return i;
            }
        }
    }
}

/// The module paths `src` refers to from `module` (its inline `mod x { … }` blocks taken into account), each
/// with the module it is referred from.
fn references(
    module: &ModPath,
    src: &str,
    inline: &mut BTreeSet<ModPath>,
) -> Vec<(ModPath, ModPath)> {
    let toks = tokens(src);
    let mut out = Vec::new();
    // Inline modules open at a brace depth (and whether they are `#[cfg(test)]`).
    let mut stack: Vec<(String, usize, bool)> = Vec::new();
    let mut depth = 0usize;
    let here = |stack: &[(String, usize, bool)]| -> ModPath {
        let mut m = module.clone();
        m.extend(stack.iter().map(|(n, _, _)| n.clone()));
        m
    };
    let resolve = |from: &ModPath, path: &[String]| -> Option<ModPath> {
        let mut base = match path.first().map(String::as_str) {
            Some("crate") => Vec::new(),
            Some("super" | "self") => from.clone(),
            _ => return None,
        };
        let mut rest = &path[usize::from(path[0] == "crate")..];
        while let Some(seg) = rest.first() {
            match seg.as_str() {
                "super" => {
                    base.pop();
                }
                "self" => {}
                _ => break,
            }
            rest = &rest[1..];
        }
        base.extend(rest.iter().cloned());
        Some(base)
    };
    let mut i = 0;
    while i < toks.len() {
        match &toks[i] {
            Tok::Punct('{') => {
                depth += 1;
                i += 1;
            }
            Tok::Punct('}') => {
                depth = depth.saturating_sub(1);
                if stack.last().is_some_and(|(_, d, _)| *d == depth) {
                    stack.pop();
                }
                i += 1;
            }
            Tok::Ident(w) if w == "mod" => {
                if let (Some(Tok::Ident(name)), Some(Tok::Punct('{'))) =
                    (toks.get(i + 1), toks.get(i + 2))
                {
                    let test = i >= 7 && toks[i - 7..i] == cfg_test();
                    stack.push((name.clone(), depth, test));
                    inline.insert(here(&stack));
                    depth += 1;
                    i += 3;
                } else {
                    i += 1;
                }
            }
            _ if stack.iter().any(|(_, _, test)| *test) => i += 1,
            Tok::Ident(w) if w == "use" => {
                let mut paths = Vec::new();
                i = use_tree(&toks, i + 1, &[], &mut paths);
                let from = here(&stack);
                for p in paths {
                    if let Some(t) = resolve(&from, &p) {
                        out.push((from.clone(), t));
                    }
                }
            }
            Tok::Ident(w)
                if matches!(w.as_str(), "crate" | "super" | "self")
                    && toks.get(i + 1) == Some(&Tok::PathSep) =>
            {
                let mut path = vec![w.clone()];
                i += 1;
                while toks.get(i) == Some(&Tok::PathSep) {
                    match toks.get(i + 1) {
                        Some(Tok::Ident(seg)) => path.push(seg.clone()),
                        _ => break,
                    }
                    i += 2;
                }
                let from = here(&stack);
                if let Some(t) = resolve(&from, &path) {
                    out.push((from, t));
                }
            }
            _ => i += 1,
        }
    }
    out
}

fn rust_files(dir: &Path, out: &mut Vec<std::path::PathBuf>) {
    let mut entries: Vec<_> = std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    entries.sort();
    for p in entries {
        if p.is_dir() {
            rust_files(&p, out);
        } else if p.extension().is_some_and(|e| e == "rs") {
            out.push(p);
        }
    }
}

/// The module a file under `src/` is (`lib.rs` and `main.rs` the root, `x/mod.rs` and `x.rs` both `x`).
fn module_of(src: &Path, file: &Path) -> ModPath {
    let rel = file.strip_prefix(src).unwrap().with_extension("");
    let mut m: ModPath = rel
        .components()
        .map(|c| c.as_os_str().to_string_lossy().into_owned())
        .collect();
    if matches!(m.last().map(String::as_str), Some("mod" | "lib" | "main")) {
        m.pop();
    }
    m
}

/// Sibling edges: parent → child → (child it refers to → files that do).
type Edges = BTreeMap<ModPath, BTreeMap<String, BTreeMap<String, BTreeSet<String>>>>;

fn sibling_edges(src: &Path) -> Edges {
    let mut files = Vec::new();
    rust_files(src, &mut files);
    let texts: Vec<String> = files
        .iter()
        .map(|f| std::fs::read_to_string(f).unwrap())
        .collect();
    let tests: BTreeSet<std::path::PathBuf> = files
        .iter()
        .zip(&texts)
        .flat_map(|(f, t)| test_files(f, t))
        .collect();
    let mut modules: BTreeSet<ModPath> = files.iter().map(|f| module_of(src, f)).collect();
    let mut refs = Vec::new();
    for (f, text) in files.iter().zip(&texts) {
        if tests.contains(f) {
            continue;
        }
        let module = module_of(src, f);
        let name = f.strip_prefix(src).unwrap().display().to_string();
        for (_, to) in references(&module, text, &mut modules) {
            refs.push((name.clone(), module.clone(), to));
        }
    }
    let mut edges = Edges::new();
    for (file, module, to) in refs {
        // The file is module `parent::me`; an edge when the path goes into another child of `parent`.
        let Some((me, parent)) = module.split_last() else {
            continue;
        };
        let k = parent.len();
        if to.len() > k && to[..k] == *parent && to[k] != *me && modules.contains(&to[..=k]) {
            edges
                .entry(parent.to_vec())
                .or_default()
                .entry(me.clone())
                .or_default()
                .entry(to[k].clone())
                .or_default()
                .insert(file);
        }
    }
    edges
}

/// The cycles among one module's children: each child from which a path leads back to it, with that path.
fn cycles(graph: &BTreeMap<String, BTreeMap<String, BTreeSet<String>>>) -> Vec<Vec<String>> {
    let mut found = Vec::new();
    let mut reported: BTreeSet<String> = BTreeSet::new();
    for start in graph.keys() {
        if reported.contains(start) {
            continue;
        }
        // Breadth first from `start`, remembering the way back.
        let mut prev: BTreeMap<String, String> = BTreeMap::new();
        let mut queue = std::collections::VecDeque::from([start.clone()]);
        'search: while let Some(n) = queue.pop_front() {
            for next in graph.get(&n).into_iter().flat_map(BTreeMap::keys) {
                if next == start {
                    let mut cycle = vec![n.clone()];
                    while let Some(p) = prev.get(cycle.last().unwrap()) {
                        cycle.push(p.clone());
                    }
                    cycle.reverse();
                    if cycle[0] != *start {
                        cycle.insert(0, start.clone());
                    }
                    reported.extend(cycle.iter().cloned());
                    found.push(cycle);
                    break 'search;
                }
                if !prev.contains_key(next) && next != start {
                    prev.insert(next.clone(), n.clone());
                    queue.push_back(next.clone());
                }
            }
        }
    }
    found
}

#[test]
fn no_sibling_modules_import_each_other() {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("src");
    let edges = sibling_edges(&src);
    let mut problems = Vec::new();
    for (parent, graph) in &edges {
        for cycle in cycles(graph) {
            let parent = if parent.is_empty() {
                "crate".to_owned()
            } else {
                parent.join("::")
            };
            let mut how = Vec::new();
            for (a, b) in cycle.iter().zip(cycle.iter().cycle().skip(1)) {
                let files: Vec<&str> = graph[a][b].iter().map(String::as_str).collect();
                how.push(format!("{a} → {b} ({})", files.join(", ")));
            }
            problems.push(format!("in {parent}: {}", how.join("; ")));
        }
    }
    assert!(
        problems.is_empty(),
        "sibling import cycles:\n{}",
        problems.join("\n")
    );
    // The walk sees the imports it must: convert's run imports its worker, train's fit its model.
    assert!(edges[&vec!["convert".to_owned()]]["run"].contains_key("worker"));
    assert!(edges[&vec!["train".to_owned()]]["fit"].contains_key("model"));
}

#[test]
fn a_cycle_is_found_and_named() {
    let mut inline = BTreeSet::new();
    let a = references(
        &vec!["m".into(), "a".into()],
        "use super::{b::{self, X}, c as d};\n// use super::e;\nfn f() { let s = \"super::e\"; crate::m::f::g(); }\nmod tests { use super::super::h; }\n#[cfg(test)]\nmod more { use super::super::k; }",
        &mut inline,
    );
    let targets: Vec<String> = a.iter().map(|(_, t)| t.join("::")).collect();
    assert_eq!(targets, ["m::b", "m::b::X", "m::c", "m::f::g", "m::h"]);
    assert_eq!(a[4].0.join("::"), "m::a::tests");
    assert!(inline.contains(&vec!["m".to_owned(), "a".to_owned(), "tests".to_owned()]));
    let graph: BTreeMap<String, BTreeMap<String, BTreeSet<String>>> =
        [("a", "b"), ("b", "c"), ("c", "a"), ("c", "d")]
            .into_iter()
            .fold(BTreeMap::new(), |mut g, (x, y)| {
                g.entry(x.to_owned())
                    .or_insert_with(BTreeMap::new)
                    .insert(y.to_owned(), BTreeSet::from(["f.rs".to_owned()]));
                g
            });
    assert_eq!(cycles(&graph), [vec!["a", "b", "c"]]);
}
