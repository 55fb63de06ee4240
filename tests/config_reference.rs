//! The configuration reference cannot go stale (issue 12): every key of the config schema — the
//! serde structs of `config::raw` (src/config.rs) and the `CanIdMap` they embed — is named in
//! README.md's "Configuration reference" and in the comments or keys of config/railquake.toml.
//!
//! The key list is derived from the Rust source with `syn` (field names, `#[serde(rename)]`,
//! `rename_all`, `flatten`, `skip`), so a new field fails this test until it is documented; the
//! failure message names the key, the struct field and the place to document it.

// Helpers outside #[test] functions may unwrap too: a panic there is a failed test.
#![allow(clippy::unwrap_used)]

use std::collections::BTreeMap;
use std::path::Path;

/// One key of the schema: the dotted table path (`""` for the root), the key, and where it is
/// declared (`raw::Eat.model_dir`).
#[derive(Debug, Clone)]
struct Key {
    table: String,
    key: String,
    origin: String,
}

/// A deserialized struct (or a variant of an untagged enum): (field name as written in TOML, type,
/// flattened, rust name).
type Fields = Vec<(String, syn::Type, bool, String)>;

fn serde_args(attrs: &[syn::Attribute]) -> Vec<syn::Meta> {
    let mut out = Vec::new();
    for a in attrs.iter().filter(|a| a.path().is_ident("serde")) {
        let list: syn::punctuated::Punctuated<syn::Meta, syn::Token![,]> = a
            .parse_args_with(syn::punctuated::Punctuated::parse_terminated)
            .unwrap();
        out.extend(list);
    }
    out
}

fn str_value(m: &syn::Meta) -> Option<String> {
    if let syn::Meta::NameValue(nv) = m
        && let syn::Expr::Lit(syn::ExprLit {
            lit: syn::Lit::Str(s),
            ..
        }) = &nv.value
    {
        return Some(s.value());
    }
    None
}

fn derives_deserialize(attrs: &[syn::Attribute]) -> bool {
    attrs.iter().any(|a| {
        a.path().is_ident("derive") && {
            let mut yes = false;
            a.parse_nested_meta(|m| {
                yes |= m.path.segments.last().unwrap().ident == "Deserialize";
                Ok(())
            })
            .unwrap();
            yes
        }
    })
}

fn rename(name: &str, rule: Option<&str>) -> String {
    match rule {
        Some("kebab-case") => name.replace('_', "-"),
        Some("camelCase") => {
            let mut s = String::new();
            let mut up = false;
            for c in name.chars() {
                if c == '_' {
                    up = true;
                } else if up {
                    s.extend(c.to_uppercase());
                    up = false;
                } else {
                    s.push(c);
                }
            }
            s
        }
        Some("snake_case") | None => name.to_owned(),
        Some(r) => panic!("rename_all = {r:?}: teach tests/config_reference.rs"),
    }
}

fn fields_of(named: &syn::FieldsNamed, rule: Option<&str>) -> Fields {
    let mut out = Vec::new();
    for f in &named.named {
        let rust = f.ident.as_ref().unwrap().to_string();
        let mut toml = rename(&rust, rule);
        let mut flatten = false;
        let mut skip = false;
        for m in serde_args(&f.attrs) {
            let p = m.path();
            if p.is_ident("rename") {
                toml = str_value(&m).unwrap();
            } else if p.is_ident("flatten") {
                flatten = true;
            } else if p.is_ident("skip") || p.is_ident("skip_deserializing") {
                skip = true;
            }
        }
        if !skip {
            out.push((toml, f.ty.clone(), flatten, rust));
        }
    }
    out
}

/// Every `#[derive(Deserialize)]` struct (and the named-field variants of enums) in `items`, also
/// inside inline modules, by type name.
fn collect(items: &[syn::Item], out: &mut BTreeMap<String, Vec<Fields>>) {
    for it in items {
        match it {
            syn::Item::Struct(s) if derives_deserialize(&s.attrs) => {
                let rule = serde_args(&s.attrs)
                    .iter()
                    .find(|m| m.path().is_ident("rename_all"))
                    .and_then(str_value);
                if let syn::Fields::Named(n) = &s.fields {
                    out.insert(s.ident.to_string(), vec![fields_of(n, rule.as_deref())]);
                }
            }
            syn::Item::Enum(e) if derives_deserialize(&e.attrs) => {
                let variants: Vec<Fields> = e
                    .variants
                    .iter()
                    .filter_map(|v| match &v.fields {
                        syn::Fields::Named(n) => Some(fields_of(n, None)),
                        _ => None,
                    })
                    .collect();
                if !variants.is_empty() {
                    out.insert(e.ident.to_string(), variants);
                }
            }
            syn::Item::Mod(m) => {
                if let Some((_, items)) = &m.content {
                    collect(items, out);
                }
            }
            _ => {}
        }
    }
}

/// The schema type a field refers to, looking through `Option`, `Vec` and `Box`.
fn inner_type(ty: &syn::Type) -> Option<String> {
    let syn::Type::Path(p) = ty else { return None };
    let last = p.path.segments.last()?;
    let name = last.ident.to_string();
    if ["Option", "Vec", "Box"].contains(&name.as_str())
        && let syn::PathArguments::AngleBracketed(a) = &last.arguments
        && let Some(syn::GenericArgument::Type(t)) = a.args.first()
    {
        return inner_type(t);
    }
    Some(name)
}

fn walk(
    types: &BTreeMap<String, Vec<Fields>>,
    ty: &str,
    table: &str,
    keys: &mut Vec<Key>,
    depth: usize,
) {
    assert!(depth < 16, "recursive config schema at {table}");
    for variant in &types[ty] {
        for (toml, fty, flatten, rust) in variant {
            let nested = inner_type(fty).filter(|t| types.contains_key(t));
            if *flatten {
                walk(types, nested.as_deref().unwrap(), table, keys, depth + 1);
                continue;
            }
            keys.push(Key {
                table: table.to_owned(),
                key: toml.clone(),
                origin: format!("{ty}.{rust}"),
            });
            if let Some(n) = nested {
                let sub = if table.is_empty() {
                    toml.clone()
                } else {
                    format!("{table}.{toml}")
                };
                walk(types, &n, &sub, keys, depth + 1);
            }
        }
    }
}

/// The schema's keys, from `raw::File` down.
fn schema_keys() -> Vec<Key> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let mut types = BTreeMap::new();
    for f in ["src/config.rs", "src/io/can/codec.rs"] {
        let text = std::fs::read_to_string(root.join(f)).unwrap();
        let file = syn::parse_file(&text).unwrap_or_else(|e| panic!("{f}: {e}"));
        collect(&file.items, &mut types);
    }
    assert!(
        types.contains_key("File"),
        "raw::File not found in src/config.rs"
    );
    let mut keys = Vec::new();
    walk(&types, "File", "", &mut keys, 0);
    keys
}

fn has_word(text: &str, word: &str) -> bool {
    text.match_indices(word).any(|(i, _)| {
        let before = text[..i].chars().next_back();
        let after = text[i + word.len()..].chars().next();
        let ident = |c: Option<char>| c.is_some_and(|c| c.is_alphanumeric() || c == '_');
        !ident(before) && !ident(after)
    })
}

/// `a.b.c` → [`a.b.c`, `a.b`, `a`]: a key may be documented with its table or an enclosing one
/// (e.g. `table = [{speed_kmh, eat_gal}]` in the `[eat]` row).
fn tables_up(table: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut t = table.to_owned();
    while !t.is_empty() {
        out.push(t.clone());
        t = t
            .rsplit_once('.')
            .map_or(String::new(), |(a, _)| a.to_owned());
    }
    out
}

/// Table names in a text: `[x]`, `[[x.y]]`, with or without backticks.
fn table_names(cell: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut rest = cell;
    while let Some(i) = rest.find('[') {
        let s = rest[i..].trim_start_matches('[');
        let Some(j) = s.find(']') else { break };
        out.push(s[..j].trim().to_owned());
        rest = &s[j..];
    }
    out
}

/// The README's configuration reference: (tables named in the row's first cell, the row).
fn readme_rows() -> Vec<(Vec<String>, String)> {
    let text = std::fs::read_to_string(concat!(env!("CARGO_MANIFEST_DIR"), "/README.md")).unwrap();
    let start = text
        .find("## Configuration reference")
        .expect("README.md has a \"## Configuration reference\" section");
    let section = &text[start..];
    let end = section[3..].find("\n## ").map_or(section.len(), |i| i + 3);
    section[..end]
        .lines()
        .filter(|l| l.starts_with('|'))
        .map(|l| {
            let first = l.trim_start_matches('|').split('|').next().unwrap_or("");
            (table_names(first), l.to_owned())
        })
        .filter(|(t, _)| !t.is_empty())
        .collect()
}

/// config/railquake.toml split at table headers, commented out or not: (table, text of the section).
fn toml_sections() -> Vec<(String, String)> {
    let text = std::fs::read_to_string(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/config/railquake.toml"
    ))
    .unwrap();
    let mut out = vec![(String::new(), String::new())];
    for line in text.lines() {
        let l = line.trim_start_matches('#').trim_start();
        if l.starts_with('[')
            && !l.starts_with("[{")
            && let Some(name) = table_names(l.split('#').next().unwrap_or("")).first()
        {
            out.push((name.clone(), String::new()));
        }
        let last = out.last_mut().unwrap();
        last.1.push_str(line);
        last.1.push('\n');
    }
    out
}

fn dotted(k: &Key) -> String {
    if k.table.is_empty() {
        k.key.clone()
    } else {
        format!("{}.{}", k.table, k.key)
    }
}

/// The derivation itself finds the keys the issue named as missing, so the check below has teeth.
#[test]
fn schema_has_the_known_keys() {
    let keys: Vec<String> = schema_keys().iter().map(dotted).collect();
    for k in [
        "eat.source",
        "eat.motions.horizontal",
        "iceoryx2.wait",
        "health.startup_grace_s",
        "input.kind",
        "input.ids.accel_base_id",
        "input.ids.sensors.sensor_id",
        "can_output.iface",
        "alarm.level.fraction_of_eat",
    ] {
        assert!(
            keys.contains(&k.to_owned()),
            "{k} not derived; got {keys:?}"
        );
    }
}

/// Every schema key is in README.md's configuration reference: in a table row whose first cell
/// names the key's table (or an enclosing table), as a whole word; a top-level table has a row.
#[test]
fn readme_documents_every_config_key() {
    let rows = readme_rows();
    let missing: Vec<String> = schema_keys()
        .iter()
        .filter(|k| {
            // A table-valued key may have a row of its own (`[[alarm.level]]`); a top-level table
            // must.
            if rows.iter().any(|(ts, _)| ts.contains(&dotted(k))) {
                return false;
            }
            if k.table.is_empty() {
                return true;
            }
            let tables = tables_up(&k.table);
            !rows
                .iter()
                .any(|(ts, row)| ts.iter().any(|t| tables.contains(t)) && has_word(row, &k.key))
        })
        .map(|k| {
            format!(
                "  `{}` (src: {}) is missing from README.md \"## Configuration reference\": add `{}` \
                 to the row for `[{}]` (add the row if there is none)",
                dotted(k),
                k.origin,
                k.key,
                k.table
            )
        })
        .collect();
    assert!(
        missing.is_empty(),
        "config keys not documented in README.md:\n{}",
        missing.join("\n")
    );
}

/// Every schema key is in config/railquake.toml (set, or in a comment) within the section of its
/// table or of an enclosing table (a commented-out `# [can_output]` header counts as a section).
#[test]
fn default_config_documents_every_config_key() {
    let sections = toml_sections();
    let missing: Vec<String> = schema_keys()
        .iter()
        .filter(|k| {
            // A table-valued key may have a header of its own (maybe commented out, as
            // `# [input.ids]`); a top-level table must.
            if sections.iter().any(|(t, _)| *t == dotted(k)) {
                return false;
            }
            if k.table.is_empty() {
                return true;
            }
            let tables = tables_up(&k.table);
            !sections
                .iter()
                .any(|(t, text)| tables.contains(t) && has_word(text, &k.key))
        })
        .map(|k| {
            format!(
                "  `{}` (src: {}) is missing from config/railquake.toml: set it or describe it in a \
                 comment in its `[{}]` section",
                dotted(k),
                k.origin,
                k.table
            )
        })
        .collect();
    assert!(
        missing.is_empty(),
        "config keys not documented in config/railquake.toml:\n{}",
        missing.join("\n")
    );
}
