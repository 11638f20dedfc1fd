"""SC2-PCR, the robust pose estimator: compatibility matrices, seeds and consensus, rigid fits."""
