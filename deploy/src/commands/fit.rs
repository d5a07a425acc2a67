//! `shapeservo fit`: a feature spec fitted to a shape file.


use anyhow::Context;


pub(crate) fn fit(
    spec: Option<std::path::PathBuf>,
    table3: Option<String>,
    print_spec: bool,
) -> anyhow::Result<()> {
    use shapeservo_deploy::fit;
    let spec = match (spec, table3) {
        (Some(path), _) => {
            let text = std::fs::read_to_string(&path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            fit::parse_spec(&text).with_context(|| format!("in {}", path.display()))?
        }
        (None, Some(kind)) => fit::table3(&kind)?,
        (None, None) => anyhow::bail!("give --spec SPEC.json or --table3 KIND"),
    };
    if print_spec {
        println!("{}", serde_json::to_string_pretty(&spec)?);
        return Ok(());
    }
    let mut text = String::new();
    std::io::Read::read_to_string(&mut std::io::stdin(), &mut text).context("reading stdin")?;
    let points = fit::parse_points(&text)?;
    println!("{}", serde_json::to_string_pretty(&fit::fit(&spec, &points)?)?);
    Ok(())
}
