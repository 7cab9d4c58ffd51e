"""GeoRay Processing algorithms, one per file, each named after its id."""


def all_algorithms():
    """A fresh instance of every GeoRay algorithm."""
    from .applycontrol import ApplyControlAlgorithm
    from .gaugediagnostics import GaugeDiagnosticsAlgorithm
    from .generatesyntheticscene import GenerateSyntheticSceneAlgorithm
    from .reconstruct import ReconstructAlgorithm
    from .scoreagainstreference import ScoreAgainstReferenceAlgorithm

    return [
        ReconstructAlgorithm(),
        ApplyControlAlgorithm(),
        ScoreAgainstReferenceAlgorithm(),
        GaugeDiagnosticsAlgorithm(),
        GenerateSyntheticSceneAlgorithm(),
    ]
