//! Means, sample standard deviations, Welch's t-test and the exact rank-sum test.

use statrs::distribution::{ContinuousCDF, StudentsT};

/// The arithmetic mean, `None` for no values.
pub fn mean(xs: &[f64]) -> Option<f64> {
    (!xs.is_empty()).then(|| xs.iter().sum::<f64>() / xs.len() as f64)
}

/// The sample variance (ddof 1), `None` for fewer than two values.
pub fn sample_variance(xs: &[f64]) -> Option<f64> {
    if xs.len() < 2 {
        return None;
    }
    let m = mean(xs)?;
    Some(xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (xs.len() - 1) as f64)
}

/// The sample standard deviation (ddof 1), `None` for fewer than two values.
pub fn sample_std(xs: &[f64]) -> Option<f64> {
    sample_variance(xs).map(f64::sqrt)
}

/// Welch's two-sample t-test (unequal variances).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WelchResult {
    /// `(mean(a) - mean(b)) / sqrt(var(a)/n_a + var(b)/n_b)`.
    pub t: f64,
    /// Welch–Satterthwaite degrees of freedom.
    pub df: f64,
    /// Two-sided p-value from Student's t with `df` degrees of freedom.
    pub p: f64,
}

/// Welch's t-test of `a` against `b`, two-sided (what `scipy.stats.ttest_ind(a, b,
/// equal_var=False)` computes). `None` when either side has fewer than two values or both
/// variances are zero (t undefined).
pub fn welch_t_test(a: &[f64], b: &[f64]) -> Option<WelchResult> {
    let (va, vb) = (sample_variance(a)?, sample_variance(b)?);
    let (sa, sb) = (va / a.len() as f64, vb / b.len() as f64);
    let se2 = sa + sb;
    if !se2.is_finite() || se2 <= 0.0 {
        return None;
    }
    let t = (mean(a)? - mean(b)?) / se2.sqrt();
    let df = se2 * se2 / (sa * sa / (a.len() - 1) as f64 + sb * sb / (b.len() - 1) as f64);
    let dist = StudentsT::new(0.0, 1.0, df).ok()?;
    // The survival function keeps precision for small p (1 - cdf would round to 0).
    let p = (2.0 * dist.sf(t.abs())).min(1.0);
    Some(WelchResult { t, df, p })
}

/// The exact two-sided rank-sum (Mann-Whitney) test of `a` against `b`: the share of all
/// `C(n_a + n_b, n_a)` ways to split the pooled values into groups of those sizes whose rank sum of
/// the first group lies at least as far from its mean as `a`'s does (midranks for ties). Without
/// ties it is `scipy.stats.mannwhitneyu(a, b, method="exact")`. With 3 runs a side it cannot go
/// below 0.1. `None` for an empty side or more than 20 values in all (too many splits).
pub fn exact_rank_sum_p(a: &[f64], b: &[f64]) -> Option<f64> {
    let (na, n) = (a.len(), a.len() + b.len());
    if a.is_empty() || b.is_empty() || n > 20 || a.iter().chain(b).any(|v| !v.is_finite()) {
        return None;
    }
    let pooled: Vec<f64> = a.iter().chain(b).copied().collect();
    // Midranks: 1-based, ties share the mean of their ranks.
    let ranks: Vec<f64> = pooled
        .iter()
        .map(|&v| {
            let below = pooled.iter().filter(|&&w| w < v).count() as f64;
            let equal = pooled.iter().filter(|&&w| w == v).count() as f64;
            below + (equal + 1.0) / 2.0
        })
        .collect();
    let centre = na as f64 * (n as f64 + 1.0) / 2.0;
    let observed = (ranks[..na].iter().sum::<f64>() - centre).abs();
    let (mut extreme, mut total) = (0u64, 0u64);
    for mask in 0u32..(1u32 << n) {
        if mask.count_ones() as usize != na {
            continue;
        }
        let sum: f64 = (0..n).filter(|&i| mask & (1 << i) != 0).map(|i| ranks[i]).sum();
        total += 1;
        if (sum - centre).abs() >= observed - 1e-9 {
            extreme += 1;
        }
    }
    Some(extreme as f64 / total as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(got: f64, want: f64, rel: f64) -> bool {
        (got - want).abs() <= rel * want.abs().max(1e-300)
    }

    /// Reference values from scipy 1.17.1 (Python 3.11.7):
    /// `r = scipy.stats.ttest_ind(a, b, equal_var=False)`; `t = r.statistic`, `p = r.pvalue`,
    /// `df = r.df`, printed with `repr(float(...))`.
    /// (name, a, b, scipy's t, p, df)
    type Case = (&'static str, &'static [f64], &'static [f64], f64, f64, f64);

    #[test]
    fn welch_matches_scipy_ttest_ind_equal_var_false() {
        #[rustfmt::skip]
        let cases: [Case; 5] = [
            ("equal n",
             &[1012.3, 980.5, 1050.1, 995.7, 1030.2], &[1100.4, 1150.2, 1080.9, 1120.6, 1135.0],
             -5.9637384920516405, 0.00033675946492828837, 7.999984891080596),
            ("unequal n",
             &[2.1, 2.5, 1.9, 2.8], &[3.0, 3.4, 2.2, 3.9, 3.1, 2.7, 3.6],
             -2.7219290944152377, 0.025197247630261845, 8.338384992609615),
            ("one large variance",
             &[10.0, 10.5, 9.8, 10.2, 10.1, 9.9], &[5.0, 40.0, -12.0, 25.0],
             -0.38822390563232206, 0.7237566736712642, 3.000476504668896),
            ("two each",
             &[1.0, 2.0], &[3.0, 5.0],
             -2.23606797749979, 0.19872738893452602, 1.4705882352941178),
            ("one side zero variance",
             &[4.0, 4.0, 4.0], &[1.0, 2.0, 3.5],
             2.5235730725761796, 0.12764325571004148, 2.0),
        ];
        for (name, a, b, t, p, df) in cases {
            let r = welch_t_test(a, b).unwrap_or_else(|| panic!("{name}: no result"));
            assert!(close(r.t, t, 1e-10), "{name}: t {} vs scipy {t}", r.t);
            assert!(close(r.df, df, 1e-9), "{name}: df {} vs scipy {df}", r.df);
            assert!(close(r.p, p, 1e-7), "{name}: p {} vs scipy {p}", r.p);
            // Swapping the sides flips t and keeps p.
            let s = welch_t_test(b, a).unwrap();
            assert!(close(s.t, -t, 1e-10) && close(s.p, p, 1e-7), "{name}: swapped");
        }
    }

    #[test]
    fn welch_is_undefined_for_tiny_or_constant_samples() {
        assert_eq!(welch_t_test(&[1.0], &[1.0, 2.0, 3.0]), None);
        assert_eq!(welch_t_test(&[1.0, 2.0], &[]), None);
        assert_eq!(welch_t_test(&[2.0, 2.0], &[5.0, 5.0, 5.0]), None);
    }

    #[test]
    fn sample_std_uses_ddof_1() {
        assert_eq!(mean(&[]), None);
        assert_eq!(sample_std(&[3.0]), None);
        // var = ((1-2)^2 + 0 + (3-2)^2) / 2 = 1
        assert!(close(sample_std(&[1.0, 2.0, 3.0]).unwrap(), 1.0, 1e-15));
        assert!(close(
            sample_std(&[2.0, 4.0, 4.0, 4.0, 5.0, 5.0, 7.0, 9.0]).unwrap(),
            2.138089935299395,
            1e-12
        ));
    }

    #[test]
    fn the_exact_rank_sum_test_counts_the_splits_as_extreme_as_the_observed_one() {
        // Fully separated 3 against 3: 2 of the C(6, 3) = 20 splits are as extreme (scipy: 0.1).
        assert_eq!(exact_rank_sum_p(&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0]), Some(0.1));
        assert_eq!(exact_rank_sum_p(&[6.0, 5.0, 4.0], &[1.0, 2.0, 3.0]), Some(0.1));
        // 5 against 3, separated: 2 of C(8, 3) = 56.
        let p = exact_rank_sum_p(&[1.0, 2.0, 3.0, 4.0, 5.0], &[6.0, 7.0, 8.0]).unwrap();
        assert!((p - 2.0 / 56.0).abs() < 1e-12, "{p}");
        // Interleaved 1,3 | 2,4: rank sum 4 of {3,4,4,5,5,6}; |4 - 5| = 1 is reached by 4 of 6.
        let p = exact_rank_sum_p(&[1.0, 3.0], &[2.0, 4.0]).unwrap();
        assert!((p - 4.0 / 6.0).abs() < 1e-12, "{p}");
        assert_eq!(exact_rank_sum_p(&[], &[1.0]), None);
        assert_eq!(exact_rank_sum_p(&[f64::NAN], &[1.0]), None);
    }
}
