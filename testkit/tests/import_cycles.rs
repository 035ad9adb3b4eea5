//! No file of a crate imports, through any chain of `use`s and paths, a file that
//! imports it back. Each crate's module tree is read from its `lib.rs` / `main.rs`
//! with `syn`; every `crate::`, `super::`, `self::` and child-module path outside
//! `#[cfg(test)]` is an edge from the file that writes it to the file that defines
//! what it names (re-exports in `lib.rs` and `mod.rs` are followed to their source).
//! A cycle is a strongly connected component of that graph with more than one file.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use syn::visit::Visit;

/// The crates' roots, relative to the workspace: every library and binary target.
const ROOTS: &[&str] = &[
    "schemas/src/lib.rs",
    "store/src/lib.rs",
    "ingest/src/lib.rs",
    "features/src/lib.rs",
    "stats/src/lib.rs",
    "bank/src/lib.rs",
    "train/src/lib.rs",
    "sim/src/lib.rs",
    "service/src/lib.rs",
    "interop/src/lib.rs",
    "testkit/src/lib.rs",
    "src/lib.rs",
    "src/main.rs",
    "src/bin/raidstore-torch/main.rs",
];

/// One module of a crate: the file that holds it, its children, and the names its
/// `pub use`s re-export (name → the path they re-export).
#[derive(Default)]
struct Module {
    file: PathBuf,
    children: BTreeMap<String, Vec<String>>,
    reexports: BTreeMap<String, Vec<String>>,
    paths: Vec<Vec<String>>,
}

/// A crate's modules, keyed by their path from the crate root (`[]` is the root).
type Tree = BTreeMap<Vec<String>, Module>;

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn is_cfg_test(attrs: &[syn::Attribute]) -> bool {
    attrs.iter().any(|a| {
        a.path().is_ident("cfg") && {
            let tokens = a.meta.require_list().map(|l| l.tokens.to_string());
            tokens.is_ok_and(|t| t.split(|c: char| !c.is_alphanumeric()).any(|w| w == "test"))
        }
    })
}

fn item_attrs(item: &syn::Item) -> &[syn::Attribute] {
    match item {
        syn::Item::Mod(m) => &m.attrs,
        syn::Item::Use(u) => &u.attrs,
        syn::Item::Fn(f) => &f.attrs,
        syn::Item::Impl(i) => &i.attrs,
        syn::Item::Struct(s) => &s.attrs,
        syn::Item::Enum(e) => &e.attrs,
        syn::Item::Const(c) => &c.attrs,
        syn::Item::Static(s) => &s.attrs,
        syn::Item::Trait(t) => &t.attrs,
        syn::Item::Type(t) => &t.attrs,
        syn::Item::Macro(m) => &m.attrs,
        _ => &[],
    }
}

/// Every path a use tree names, flattened (`a::{b, c::*}` → `a::b`, `a::c::*`), with
/// the name it binds (the last segment, or the `as` name).
fn flatten_use(
    tree: &syn::UseTree,
    prefix: &mut Vec<String>,
    out: &mut Vec<(Vec<String>, String)>,
) {
    match tree {
        syn::UseTree::Path(p) => {
            prefix.push(p.ident.to_string());
            flatten_use(&p.tree, prefix, out);
            prefix.pop();
        }
        syn::UseTree::Name(n) => {
            let mut path = prefix.clone();
            let name = n.ident.to_string();
            if name != "self" {
                path.push(name.clone());
            }
            let bound = path.last().cloned().unwrap_or_default();
            out.push((path, bound));
        }
        syn::UseTree::Rename(r) => {
            let mut path = prefix.clone();
            if r.ident != "self" {
                path.push(r.ident.to_string());
            }
            out.push((path, r.rename.to_string()));
        }
        syn::UseTree::Glob(_) => {
            let mut path = prefix.clone();
            path.push("*".into());
            out.push((path, "*".into()));
        }
        syn::UseTree::Group(g) => g.items.iter().for_each(|t| flatten_use(t, prefix, out)),
    }
}

/// Collects every path outside `#[cfg(test)]` items.
#[derive(Default)]
struct Paths {
    paths: Vec<Vec<String>>,
}

impl<'ast> Visit<'ast> for Paths {
    fn visit_item(&mut self, item: &'ast syn::Item) {
        if !is_cfg_test(item_attrs(item)) {
            syn::visit::visit_item(self, item);
        }
    }
    fn visit_impl_item_fn(&mut self, f: &'ast syn::ImplItemFn) {
        if !is_cfg_test(&f.attrs) {
            syn::visit::visit_impl_item_fn(self, f);
        }
    }
    fn visit_item_use(&mut self, u: &'ast syn::ItemUse) {
        let mut out = Vec::new();
        flatten_use(&u.tree, &mut Vec::new(), &mut out);
        self.paths.extend(out.into_iter().map(|(p, _)| p));
    }
    /// `pub(super)` and `pub(in crate::a)` say who may see an item: no import.
    fn visit_visibility(&mut self, _: &'ast syn::Visibility) {}
    fn visit_path(&mut self, p: &'ast syn::Path) {
        self.paths
            .push(p.segments.iter().map(|s| s.ident.to_string()).collect());
        syn::visit::visit_path(self, p);
    }
}

/// The file that holds module `name` declared in `parent` (a file), per Rust's rules.
fn child_file(parent: &Path, name: &str, path_attr: Option<String>) -> PathBuf {
    let dir = parent.parent().unwrap();
    if let Some(p) = path_attr {
        return dir.join(p);
    }
    let stem = parent.file_stem().unwrap().to_str().unwrap();
    let base = if ["lib", "main", "mod"].contains(&stem) {
        dir.to_path_buf()
    } else {
        dir.join(stem)
    };
    let flat = base.join(format!("{name}.rs"));
    if flat.exists() {
        flat
    } else {
        base.join(name).join("mod.rs")
    }
}

fn path_attr(attrs: &[syn::Attribute]) -> Option<String> {
    attrs
        .iter()
        .find(|a| a.path().is_ident("path"))
        .and_then(|a| match &a.meta {
            syn::Meta::NameValue(nv) => match &nv.value {
                syn::Expr::Lit(syn::ExprLit {
                    lit: syn::Lit::Str(s),
                    ..
                }) => Some(s.value()),
                _ => None,
            },
            _ => None,
        })
}

/// A crate root or `mod.rs`, whose `pub use`s only re-export.
fn is_facade(file: &Path) -> bool {
    file.file_name()
        .is_some_and(|n| n == "lib.rs" || n == "mod.rs" || n == "main.rs")
}

/// Reads module `at` from `file` and, recursively, its file-backed children.
fn read_module(tree: &mut Tree, at: Vec<String>, file: PathBuf) {
    let text = std::fs::read_to_string(&file).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    let parsed = syn::parse_file(&text).unwrap_or_else(|e| panic!("{}: {e}", file.display()));
    let mut module = Module {
        file: file.clone(),
        ..Module::default()
    };
    let mut visitor = Paths::default();
    for item in &parsed.items {
        if is_cfg_test(item_attrs(item)) {
            continue;
        }
        match item {
            syn::Item::Mod(m) if m.content.is_none() => {
                let mut child = at.clone();
                child.push(m.ident.to_string());
                module.children.insert(m.ident.to_string(), child.clone());
                read_module(
                    tree,
                    child,
                    child_file(&file, &m.ident.to_string(), path_attr(&m.attrs)),
                );
            }
            syn::Item::Use(u)
                if matches!(
                    u.vis,
                    syn::Visibility::Public(_) | syn::Visibility::Restricted(_)
                ) =>
            {
                let mut out = Vec::new();
                flatten_use(&u.tree, &mut Vec::new(), &mut out);
                for (path, bound) in out {
                    module.reexports.insert(bound, path);
                }
                // A facade's re-export is no dependency of its own: whoever names
                // the item through it gets an edge to the item's file instead.
                if !is_facade(&file) {
                    visitor.visit_item(item);
                }
            }
            _ => visitor.visit_item(item),
        }
    }
    module.paths = visitor.paths;
    tree.insert(at, module);
}

/// The absolute module path a path written in module `at` starts from, and the rest
/// of its segments; `None` for paths into other crates or into local items.
fn anchor(tree: &Tree, at: &[String], path: &[String]) -> Option<(Vec<String>, Vec<String>)> {
    let first = path.first()?;
    let mut base = at.to_vec();
    let mut rest = path;
    match first.as_str() {
        "crate" => {
            base.clear();
            rest = &path[1..];
        }
        "self" => rest = &path[1..],
        "super" => {
            while rest.first().is_some_and(|s| s == "super") {
                base.pop()?;
                rest = &rest[1..];
            }
        }
        _ if tree[at].children.contains_key(first) => {}
        _ => return None,
    }
    Some((base, rest.to_vec()))
}

/// The module that defines what `rest` names from module `base`, following
/// re-exports; `depth` stops a re-export loop.
fn resolve(tree: &Tree, mut base: Vec<String>, rest: &[String], depth: usize) -> Vec<String> {
    for (i, seg) in rest.iter().enumerate() {
        let module = &tree[&base];
        if let Some(child) = module.children.get(seg) {
            base = child.clone();
            continue;
        }
        if let Some(target) = module.reexports.get(seg) {
            if depth < 8 {
                if let Some((b, r)) = anchor(tree, &base, target) {
                    let mut r = r;
                    r.extend_from_slice(&rest[i + 1..]);
                    return resolve(tree, b, &r, depth + 1);
                }
            }
        }
        break;
    }
    base
}

/// The crate's file-level import graph: file → the files it names.
fn graph(tree: &Tree) -> BTreeMap<PathBuf, BTreeSet<PathBuf>> {
    let mut edges: BTreeMap<PathBuf, BTreeSet<PathBuf>> = BTreeMap::new();
    for (at, module) in tree {
        let from = module.file.clone();
        let targets = edges.entry(from.clone()).or_default();
        for path in &module.paths {
            let Some((base, rest)) = anchor(tree, at, path) else {
                continue;
            };
            let to = &tree[&resolve(tree, base, &rest, 0)].file;
            if *to != from {
                targets.insert(to.clone());
            }
        }
    }
    edges
}

/// Strongly connected components with more than one file (Tarjan's algorithm).
fn cycles(edges: &BTreeMap<PathBuf, BTreeSet<PathBuf>>) -> Vec<Vec<PathBuf>> {
    struct Tarjan<'a> {
        edges: &'a BTreeMap<PathBuf, BTreeSet<PathBuf>>,
        index: BTreeMap<&'a PathBuf, (usize, usize)>,
        stack: Vec<&'a PathBuf>,
        on_stack: BTreeSet<&'a PathBuf>,
        found: Vec<Vec<PathBuf>>,
    }
    impl<'a> Tarjan<'a> {
        fn visit(&mut self, v: &'a PathBuf) -> usize {
            let n = self.index.len();
            self.index.insert(v, (n, n));
            self.stack.push(v);
            self.on_stack.insert(v);
            let mut low = n;
            for w in self.edges.get(v).into_iter().flatten() {
                if let Some(&(wi, _)) = self.index.get(w) {
                    if self.on_stack.contains(w) {
                        low = low.min(wi);
                    }
                } else {
                    low = low.min(self.visit(w));
                }
            }
            if low == n {
                let mut component = Vec::new();
                while let Some(w) = self.stack.pop() {
                    self.on_stack.remove(w);
                    component.push(w.clone());
                    if w == v {
                        break;
                    }
                }
                if component.len() > 1 {
                    component.sort();
                    self.found.push(component);
                }
            }
            low
        }
    }
    let mut t = Tarjan {
        edges,
        index: BTreeMap::new(),
        stack: Vec::new(),
        on_stack: BTreeSet::new(),
        found: Vec::new(),
    };
    for v in edges.keys() {
        if !t.index.contains_key(v) {
            t.visit(v);
        }
    }
    t.found
}

#[test]
fn no_file_of_a_crate_imports_a_file_that_imports_it_back() {
    let root = workspace();
    let mut found = Vec::new();
    for crate_root in ROOTS {
        let mut tree = Tree::new();
        read_module(&mut tree, Vec::new(), root.join(crate_root));
        let edges = graph(&tree);
        for component in cycles(&edges) {
            if std::env::var_os("IMPORT_CYCLES_VERBOSE").is_some() {
                for f in &component {
                    let to: Vec<_> = edges[f].iter().filter(|t| component.contains(t)).collect();
                    eprintln!("{} -> {to:?}", f.display());
                }
            }
            let files: Vec<String> = component
                .iter()
                .map(|f| f.strip_prefix(&root).unwrap_or(f).display().to_string())
                .collect();
            found.push(files.join(" <-> "));
        }
    }
    assert!(
        found.is_empty(),
        "{} import cycle(s) between files:\n  {}",
        found.len(),
        found.join("\n  ")
    );
}

#[test]
fn a_cycle_through_a_reexport_is_found() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("lib.rs"), "mod a; mod b; pub use b::Thing;").unwrap();
    std::fs::write(
        dir.path().join("a.rs"),
        "pub fn f() -> crate::Thing { todo!() }",
    )
    .unwrap();
    std::fs::write(
        dir.path().join("b.rs"),
        "pub struct Thing; fn g() { super::a::f(); }",
    )
    .unwrap();
    let mut tree = Tree::new();
    read_module(&mut tree, Vec::new(), dir.path().join("lib.rs"));
    let found = cycles(&graph(&tree));
    assert_eq!(found.len(), 1, "{found:?}");
    assert_eq!(
        found[0],
        vec![dir.path().join("a.rs"), dir.path().join("b.rs")]
    );
}

#[test]
fn test_modules_and_one_way_imports_are_no_cycle() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("lib.rs"), "mod a; mod b;").unwrap();
    std::fs::write(
        dir.path().join("a.rs"),
        "use crate::b::g; pub fn f() { g() }",
    )
    .unwrap();
    std::fs::write(
        dir.path().join("b.rs"),
        "pub fn g() {}\n#[cfg(test)]\nmod tests { use crate::a::f; }",
    )
    .unwrap();
    let mut tree = Tree::new();
    read_module(&mut tree, Vec::new(), dir.path().join("lib.rs"));
    assert!(cycles(&graph(&tree)).is_empty());
}

#[test]
fn a_visibility_scoped_to_the_parent_is_no_import_of_it() {
    let dir = tempfile::tempdir().unwrap();
    std::fs::create_dir(dir.path().join("a")).unwrap();
    std::fs::write(dir.path().join("lib.rs"), "mod a;").unwrap();
    std::fs::write(dir.path().join("a/mod.rs"), "mod c; fn g() { c::f() }").unwrap();
    std::fs::write(dir.path().join("a/c.rs"), "pub(super) fn f() {}").unwrap();
    let mut tree = Tree::new();
    read_module(&mut tree, Vec::new(), dir.path().join("lib.rs"));
    assert!(cycles(&graph(&tree)).is_empty());
}
