//! Quoting values into SQL text: string literals and `IN` lists.

/// `s` with single quotes doubled, for use inside a SQL string literal.
pub fn sql_literal(s: &str) -> String {
    s.replace('\'', "''")
}

/// The predicate `column IN ('v1', 'v2', ...)`, every value quoted and escaped
/// (`FALSE` for no values, which SQL's empty `IN ()` cannot say).
pub fn sql_in_list<S: AsRef<str>>(column: &str, values: &[S]) -> String {
    if values.is_empty() {
        return "FALSE".to_string();
    }
    let quoted: Vec<String> = values
        .iter()
        .map(|v| format!("'{}'", sql_literal(v.as_ref())))
        .collect();
    format!("{column} IN ({})", quoted.join(", "))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_lists_quote_and_escape_every_value() {
        assert_eq!(sql_in_list("id", &["a", "o'k"]), "id IN ('a', 'o''k')");
        assert_eq!(sql_in_list::<&str>("id", &[]), "FALSE");
    }
}
