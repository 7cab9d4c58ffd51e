<!DOCTYPE qgis PUBLIC 'http://mrcc.com/qgis.dtd' 'SYSTEM'>
<qgis maxScale="0" minScale="1e+08" hasScaleBasedVisibilityFlag="0" styleCategories="AllStyleCategories" version="3.22.16-Białowieża">
  <flags>
    <Identifiable>1</Identifiable>
    <Removable>1</Removable>
    <Searchable>1</Searchable>
    <Private>0</Private>
  </flags>
  <temporal mode="0" enabled="0" fetchMode="0">
    <fixedRange>
      <start></start>
      <end></end>
    </fixedRange>
  </temporal>
  <customproperties>
    <Option type="Map">
      <Option type="QString" name="identify/format" value="Value"/>
    </Option>
  </customproperties>
  <pipe-data-defined-properties>
    <Option type="Map">
      <Option type="QString" name="name" value=""/>
      <Option name="properties"/>
      <Option type="QString" name="type" value="collection"/>
    </Option>
  </pipe-data-defined-properties>
  <pipe>
    <provider>
      <resampling maxOversampling="2" enabled="false" zoomedInResamplingMethod="nearestNeighbour" zoomedOutResamplingMethod="nearestNeighbour"/>
    </provider>
    <rasterrenderer classificationMax="100" alphaBand="-1" classificationMin="0" type="singlebandpseudocolor" opacity="1" band="1" nodataColor="">
      <minMaxOrigin>
        <limits>CumulativeCut</limits>
        <extent>WholeRaster</extent>
        <statAccuracy>Estimated</statAccuracy>
        <cumulativeCutLower>0.02</cumulativeCutLower>
        <cumulativeCutUpper>0.98</cumulativeCutUpper>
        <stdDevFactor>2</stdDevFactor>
      </minMaxOrigin>
      <rastershader>
        <colorrampshader minimumValue="0" maximumValue="100" classificationMode="1" colorRampType="INTERPOLATED" labelPrecision="6" clip="0">
          <colorramp type="gradient" name="[source]">
            <Option type="Map">
              <Option type="QString" name="color1" value="27,94,58,255"/>
              <Option type="QString" name="color2" value="244,241,238,255"/>
              <Option type="QString" name="discrete" value="0"/>
              <Option type="QString" name="rampType" value="gradient"/>
              <Option type="QString" name="stops" value="0.15;77,154,74,255:0.3;166,207,106,255:0.45;241,233,161,255:0.6;227,177,98,255:0.75;185,113,58,255:0.9;140,90,74,255"/>
            </Option>
            <prop k="color1" v="27,94,58,255"/>
            <prop k="color2" v="244,241,238,255"/>
            <prop k="discrete" v="0"/>
            <prop k="rampType" v="gradient"/>
            <prop k="stops" v="0.15;77,154,74,255:0.3;166,207,106,255:0.45;241,233,161,255:0.6;227,177,98,255:0.75;185,113,58,255:0.9;140,90,74,255"/>
          </colorramp>
          <item alpha="255" label="0.0 m" value="0" color="#1b5e3a"/>
          <item alpha="255" label="15.0 m" value="15" color="#4d9a4a"/>
          <item alpha="255" label="30.0 m" value="30" color="#a6cf6a"/>
          <item alpha="255" label="45.0 m" value="45" color="#f1e9a1"/>
          <item alpha="255" label="60.0 m" value="60" color="#e3b162"/>
          <item alpha="255" label="75.0 m" value="75" color="#b9713a"/>
          <item alpha="255" label="90.0 m" value="90" color="#8c5a4a"/>
          <item alpha="255" label="100.0 m" value="100" color="#f4f1ee"/>
          <rampLegendSettings prefix="" orientation="2" useContinuousLegend="1" minimumLabel="" maximumLabel="" suffix=" m" direction="0">
            <numericFormat id="basic">
              <Option type="Map">
                <Option type="QChar" name="decimal_separator" value=""/>
                <Option type="int" name="decimals" value="1"/>
                <Option type="int" name="rounding_type" value="0"/>
                <Option type="bool" name="show_plus" value="false"/>
                <Option type="bool" name="show_thousand_separator" value="true"/>
                <Option type="bool" name="show_trailing_zeros" value="true"/>
                <Option type="QChar" name="thousand_separator" value=""/>
              </Option>
            </numericFormat>
          </rampLegendSettings>
        </colorrampshader>
      </rastershader>
    </rasterrenderer>
    <brightnesscontrast gamma="1" contrast="0" brightness="0"/>
    <huesaturation grayscaleMode="0" invertColors="0" colorizeRed="255" colorizeBlue="128" colorizeStrength="100" colorizeOn="0" saturation="0" colorizeGreen="128"/>
    <rasterresampler maxOversampling="2"/>
    <resamplingStage>resamplingFilter</resamplingStage>
  </pipe>
  <blendMode>0</blendMode>
</qgis>
